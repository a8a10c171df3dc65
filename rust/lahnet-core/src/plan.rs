//! The geometry plan: everything the network needs that depends only on coordinates,
//! built in one call per cloud (so it can run in a DataLoader worker).
//!
//! Level `l` holds the voxels at stride `2^l` (level 0 = the input voxels, in input order;
//! coarser levels sorted, so they do not depend on the input order). Per level: a 3³
//! stride-1 kernel map; between levels: the stride-2 kernel map (also used, reversed, by
//! the transposed convolutions) and the parent index; at level 0 the occupancy mask of the
//! first convolution (FCGF's `conv1`, kernel 7 indoors, on a constant input), optionally
//! its pair map; and the LSH windows where transformers run.

use crate::columns::Columns;
use crate::error::{invalid, Result};
use crate::kernel_map::{
    downsample, kernel_offsets, strided_columns, submanifold, submanifold_columns, Coord,
    CoordTable, KernelMap,
};
use crate::windows::{check_window_size, partition, PartitionParams};
use rayon::prelude::*;

/// Deepest hierarchy accepted (stride 2^7 = 128 voxels).
pub const MAX_LEVELS: usize = 8;

/// Windows of `size` voxels at `level`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowSpec {
    pub level: usize,
    pub size: usize,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlanParams {
    pub levels: usize,
    pub conv1_kernel: usize,
    /// Also build the first convolution's pair map (not needed by the network, whose
    /// first layer runs on the occupancy mask; kept for general convolutions and tests).
    pub conv1_map: bool,
    pub windows: Vec<WindowSpec>,
    pub partition: PartitionParams,
}

impl Default for PlanParams {
    /// The paper's LAHNet on FCGF's indoor backbone: 4 levels, conv1 kernel 7, Group
    /// Transformer windows of 128 at stride 2 and 64 at stride 8, Interaction Transformer
    /// windows of 32 at stride 8.
    fn default() -> Self {
        Self {
            levels: 4,
            conv1_kernel: 7,
            conv1_map: false,
            windows: vec![
                WindowSpec {
                    level: 1,
                    size: 128,
                },
                WindowSpec { level: 3, size: 64 },
                WindowSpec { level: 3, size: 32 },
            ],
            partition: PartitionParams::default(),
        }
    }
}

/// Windows of one spec: row-major `(num_windows, size)` voxel indices of the level, -1 padded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlanWindows {
    pub spec: WindowSpec,
    pub index: Vec<i64>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// Voxel coordinates of each level, in that level's voxel units.
    pub coords: Vec<Vec<Coord>>,
    /// `parents[l][i]`: the level-`l+1` voxel containing level-`l` voxel `i`.
    pub parents: Vec<Vec<u32>>,
    /// The first convolution (kernel `conv1_kernel`) at level 0, if asked for.
    pub conv1: Option<KernelMap>,
    /// Level 0's neighbourhood occupancy for `conv1_kernel` (see [`occupancy`]): row-major
    /// `(N, ⌈k³/64⌉)` words.
    pub occupancy: Vec<u64>,
    /// 3³ stride-1 maps, one per level.
    pub sub3: Vec<KernelMap>,
    /// Stride-2 kernel-3 maps from level `l` (input) to level `l+1` (output).
    pub down: Vec<KernelMap>,
    pub windows: Vec<PlanWindows>,
}

fn check(coords: &[Coord], params: &PlanParams) -> Result<()> {
    if coords.is_empty() {
        return invalid("cannot plan an empty cloud: it has no voxels");
    }
    kernel_offsets(params.conv1_kernel)?; // checks the conv1 kernel size
    if params.levels == 0 || params.levels > MAX_LEVELS {
        return invalid(format!(
            "levels must be in [1, {MAX_LEVELS}], got {}",
            params.levels
        ));
    }
    for w in &params.windows {
        check_window_size(w.size)?;
        if w.level >= params.levels {
            return invalid(format!(
                "a window level must be below levels = {}, got {}",
                params.levels, w.level
            ));
        }
    }
    Ok(())
}

/// Builds the plan of one voxelised cloud (unique integer voxel coordinates).
pub fn plan(coords: Vec<Coord>, params: &PlanParams) -> Result<Plan> {
    check(coords.as_slice(), params)?;
    // Level 0 sorted into columns once: its occupancy mask and its 3³ map both sweep them.
    let columns0 = Columns::new(&coords)?;
    // The occupancy mask and the level hierarchy are independent: built side by side.
    let (occ, built) = rayon::join(
        || columns0.occupancy(params.conv1_kernel),
        || hierarchy(&coords, &columns0, params),
    );
    let Hierarchy {
        coarse,
        columns,
        parents,
        down,
        conv1,
    } = built?;
    let mut levels = vec![coords];
    levels.extend(coarse);
    let sorted: Vec<&Columns> = std::iter::once(&columns0).chain(&columns).collect();
    let (sub3, windows) = rayon::join(
        || {
            sorted
                .par_iter()
                .map(|c| submanifold_columns(c, 3))
                .collect::<Result<Vec<_>>>()
        },
        || {
            params
                .windows
                .iter()
                .map(|&spec| level_windows(&levels[spec.level], spec, &params.partition))
                .collect::<Result<Vec<_>>>()
        },
    );
    Ok(Plan {
        coords: levels,
        parents,
        conv1,
        occupancy: occ,
        sub3: sub3?,
        down,
        windows: windows?,
    })
}

/// Everything per level but the stride-1 maps and the windows.
struct Hierarchy {
    coarse: Vec<Vec<Coord>>,
    /// The coarse levels sorted into columns.
    columns: Vec<Columns>,
    parents: Vec<Vec<u32>>,
    down: Vec<KernelMap>,
    conv1: Option<KernelMap>,
}

fn hierarchy(coords: &[Coord], columns0: &Columns, params: &PlanParams) -> Result<Hierarchy> {
    let conv1 = if params.conv1_map {
        Some(submanifold(
            coords,
            &CoordTable::new(coords)?,
            params.conv1_kernel,
        )?)
    } else {
        None
    };
    let mut h = Hierarchy {
        coarse: Vec::new(),
        columns: Vec::new(),
        parents: Vec::new(),
        down: Vec::new(),
        conv1,
    };
    for l in 1..params.levels {
        let (fine, fine_columns) = match l {
            1 => (coords, columns0),
            _ => (h.coarse[l - 2].as_slice(), &h.columns[l - 2]),
        };
        let (coarse, parent) = downsample(fine);
        let columns = Columns::new(&coarse)?;
        h.down.push(strided_columns(fine_columns, &columns));
        h.columns.push(columns);
        h.coarse.push(coarse);
        h.parents.push(parent);
    }
    Ok(h)
}

fn level_windows(coords: &[Coord], spec: WindowSpec, p: &PartitionParams) -> Result<PlanWindows> {
    let pts: Vec<[f32; 3]> = coords
        .par_iter()
        .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32])
        .collect();
    let index = partition(&pts, p)?.windows(spec.size)?;
    Ok(PlanWindows { spec, index })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shell(n: i32) -> Vec<Coord> {
        // Voxels of a sphere shell: surface-like occupancy, as in a scan.
        let mut v = Vec::new();
        for x in -n..=n {
            for y in -n..=n {
                for z in -n..=n {
                    let r2 = x * x + y * y + z * z;
                    if (n - 1) * (n - 1) <= r2 && r2 <= n * n {
                        v.push([x, y, z]);
                    }
                }
            }
        }
        v
    }

    #[test]
    fn plan_is_consistent() {
        let c = shell(24);
        let n = c.len();
        let p = plan(c, &PlanParams::default()).unwrap();
        assert_eq!(p.coords.len(), 4);
        assert_eq!(p.coords[0].len(), n);
        for l in 0..3 {
            assert_eq!(p.parents[l].len(), p.coords[l].len());
            assert_eq!(p.down[l].n_in, p.coords[l].len());
            assert_eq!(p.down[l].n_out, p.coords[l + 1].len());
            // Every fine voxel reaches its parent through exactly one offset.
            assert!(p.down[l].num_pairs() >= p.coords[l].len());
        }
        assert!(p.conv1.is_none());
        assert_eq!(p.occupancy.len(), p.coords[0].len() * 6);
        for w in &p.windows {
            let m = p.coords[w.spec.level].len();
            let mut seen: Vec<i64> = w.index.iter().copied().filter(|&i| i >= 0).collect();
            seen.sort();
            assert_eq!(seen, (0..m as i64).collect::<Vec<_>>());
            assert_eq!(w.index.len() % w.spec.size, 0);
        }
    }

    #[test]
    fn coarse_levels_ignore_input_order() {
        let c = shell(12);
        let mut r = c.clone();
        r.reverse();
        let a = plan(c, &PlanParams::default()).unwrap();
        let b = plan(r, &PlanParams::default()).unwrap();
        assert_eq!(a.coords[1..], b.coords[1..]);
        assert_eq!(a.sub3[1..], b.sub3[1..]);
        assert_eq!(a.windows[1..], b.windows[1..]);
    }

    #[test]
    fn bad_params_are_errors() {
        let c = shell(5);
        assert!(plan(Vec::new(), &PlanParams::default()).is_err());
        let p = PlanParams {
            levels: 0,
            ..Default::default()
        };
        assert!(plan(c.clone(), &p).is_err());
        let mut p = PlanParams::default();
        p.windows[0].level = 4;
        assert!(plan(c.clone(), &p).is_err());
        let p = PlanParams {
            conv1_kernel: 6,
            ..Default::default()
        };
        assert!(plan(c, &p).is_err());
    }
}
