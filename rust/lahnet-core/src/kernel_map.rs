//! Sparse-convolution kernel maps: for every kernel offset, the (input voxel, output voxel)
//! pairs it connects, and the coordinate hierarchy (stride-2 parents) they run on.
//!
//! Conventions, shared with the torch side (`lahnet_rs.model.sparse`) and with dense
//! `torch.nn.functional.conv3d` (cross-correlation), coordinates in voxels of each level:
//! * a stride-1 convolution of odd kernel size `k` gives output `x` the inputs `x + d`,
//!   `d ∈ [-k/2, k/2]³`;
//! * a stride-2 convolution of kernel 3 gives coarse output `y` the fine inputs `2y + d`,
//!   `d ∈ [-1, 1]³` (dense `conv3d(stride=2, padding=1)`); the transposed convolution
//!   uses the same pairs the other way round (dense `conv_transpose3d(stride=2, padding=1)`);
//! * offset `d` is kernel slot `((dx + r)·k + (dy + r))·k + (dz + r)`, `r = k/2`, the layout of
//!   a dense `(k, k, k)` weight.
//!
//! Pairs are grouped by offset (CSR), and within an offset ordered by output voxel, so the
//! maps are the same whatever the thread count.

use crate::columns::Columns;
use crate::error::{invalid, Result};
use rayon::prelude::*;

pub type Coord = [i32; 3];

/// Largest kernel side accepted (a 15³ kernel already has 3375 offsets).
pub const MAX_KERNEL: usize = 15;
const EMPTY: u32 = crate::columns::NONE;
const CHUNK: usize = 1024;
/// Coordinates are kept within ±2^29 so `2c + d` never overflows `i32`.
pub const COORD_RANGE: i32 = 1 << 29;

/// Coordinates -> index, open addressing with linear probing (load ≤ 1/2).
#[derive(Debug, Clone)]
pub struct CoordTable {
    keys: Vec<Coord>,
    vals: Vec<u32>,
    mask: usize,
}

#[inline]
fn hash(c: &Coord) -> usize {
    let h = (c[0] as u32 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (c[1] as u32 as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (c[2] as u32 as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    (h ^ (h >> 29)) as usize
}

impl CoordTable {
    /// Indexes `coords`; duplicated coordinates are an error (a voxel set has none).
    pub fn new(coords: &[Coord]) -> Result<Self> {
        if coords.len() >= EMPTY as usize {
            return invalid(format!("too many voxels: {}", coords.len()));
        }
        let cap = (coords.len() * 2).next_power_of_two().max(16);
        let mut t = Self {
            keys: vec![[0; 3]; cap],
            vals: vec![EMPTY; cap],
            mask: cap - 1,
        };
        for (i, c) in coords.iter().enumerate() {
            if c.iter().any(|x| x.abs() >= COORD_RANGE) {
                return invalid(format!(
                    "voxel coordinates must lie within ±2^29, row {i} is {c:?} \
                     (is the voxel size far too small?)"
                ));
            }
            let mut s = hash(c) & t.mask;
            while t.vals[s] != EMPTY {
                if t.keys[s] == *c {
                    let j = t.vals[s];
                    return invalid(format!(
                        "voxel coordinates must be unique: rows {j} and {i} are both {c:?}"
                    ));
                }
                s = (s + 1) & t.mask;
            }
            t.keys[s] = *c;
            t.vals[s] = i as u32;
        }
        Ok(t)
    }

    #[inline]
    pub fn get(&self, c: &Coord) -> Option<u32> {
        let mut s = hash(c) & self.mask;
        loop {
            let v = self.vals[s];
            if v == EMPTY {
                return None;
            }
            if self.keys[s] == *c {
                return Some(v);
            }
            s = (s + 1) & self.mask;
        }
    }
}

/// Pairs of one convolution, grouped by kernel offset: offset `k` owns
/// `input[ptr[k]..ptr[k+1]]` and `output[ptr[k]..ptr[k+1]]`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct KernelMap {
    pub kernel_size: usize,
    pub input: Vec<u32>,
    pub output: Vec<u32>,
    pub ptr: Vec<usize>,
    pub n_in: usize,
    pub n_out: usize,
}

impl KernelMap {
    pub fn volume(&self) -> usize {
        self.kernel_size.pow(3)
    }

    pub fn num_pairs(&self) -> usize {
        self.input.len()
    }
}

/// The offsets of an odd kernel in weight-slot order.
pub fn kernel_offsets(kernel_size: usize) -> Result<Vec<Coord>> {
    if kernel_size.is_multiple_of(2) || kernel_size > MAX_KERNEL {
        return invalid(format!(
            "kernel_size must be odd and at most {MAX_KERNEL}, got {kernel_size}"
        ));
    }
    let r = (kernel_size / 2) as i32;
    let mut out = Vec::with_capacity(kernel_size.pow(3));
    for dx in -r..=r {
        for dy in -r..=r {
            for dz in -r..=r {
                out.push([dx, dy, dz]);
            }
        }
    }
    Ok(out)
}

/// Output `j` reads input `scale·out[j] + d` for every offset `d` present in `table`: a
/// neighbour table by hash probes, then the map [`from_table`] builds from it.
fn build(
    table: &CoordTable,
    n_in: usize,
    out: &[Coord],
    offsets: &[Coord],
    scale: i32,
    kernel_size: usize,
) -> KernelMap {
    let mut found = vec![EMPTY; out.len() * offsets.len()];
    found
        .par_chunks_mut(offsets.len())
        .zip(out.par_iter())
        .for_each(|(row, c)| {
            for (slot, d) in row.iter_mut().zip(offsets) {
                let q = [
                    c[0] * scale + d[0],
                    c[1] * scale + d[1],
                    c[2] * scale + d[2],
                ];
                *slot = table.get(&q).unwrap_or(EMPTY);
            }
        });
    from_table(n_in, kernel_size, &found, None)
}

/// `buf` cut at the offsets `ptr` (ascending, from 0 to `buf.len()`): one mutable slice
/// per range, so parallel tasks can each fill their own.
pub(crate) fn split_ranges<'a, T>(buf: &'a mut [T], ptr: &[usize]) -> Vec<&'a mut [T]> {
    let mut parts = Vec::with_capacity(ptr.len() - 1);
    let mut rest = buf;
    for w in ptr.windows(2) {
        let (head, tail) = rest.split_at_mut(w[1] - w[0]);
        parts.push(head);
        rest = tail;
    }
    parts
}

/// The map of a neighbour table: row `rank[j]` of `table` (row `j` without `rank`; `k³`
/// entries) holds, per offset, the input that output `j` reads, or `EMPTY`. Counted per
/// chunk of outputs, then each chunk writes its pairs straight into its place in every
/// offset's range. The table holds `k³` entries per output while the map is built.
fn from_table(n_in: usize, kernel_size: usize, table: &[u32], rank: Option<&[u32]>) -> KernelMap {
    let k = kernel_size.pow(3);
    let n_out = table.len() / k;
    let row = |j: usize| {
        let s = rank.map_or(j, |r| r[j] as usize) * k;
        &table[s..s + k]
    };
    let rows = |ci: usize| ci * CHUNK..((ci + 1) * CHUNK).min(n_out);
    let chunks = n_out.div_ceil(CHUNK);
    let counts: Vec<Vec<usize>> = (0..chunks)
        .into_par_iter()
        .map(|ci| {
            let mut c = vec![0usize; k];
            for j in rows(ci) {
                for (n, &i) in c.iter_mut().zip(row(j)) {
                    *n += usize::from(i != EMPTY);
                }
            }
            c
        })
        .collect();
    // Offset-major bounds: offset `o`, then chunk `ci` within it.
    let mut ptr = Vec::with_capacity(k + 1);
    let mut bounds = Vec::with_capacity(k * chunks + 1);
    let mut at = 0;
    for o in 0..k {
        ptr.push(at);
        for c in &counts {
            bounds.push(at);
            at += c[o];
        }
    }
    ptr.push(at);
    bounds.push(at);
    let mut input = vec![0u32; at];
    let mut output = vec![0u32; at];
    let mut parts: Vec<Vec<(&mut [u32], &mut [u32])>> =
        (0..chunks).map(|_| Vec::with_capacity(k)).collect();
    let pieces = split_ranges(&mut input, &bounds)
        .into_iter()
        .zip(split_ranges(&mut output, &bounds));
    for (p, piece) in pieces.enumerate() {
        parts[p % chunks].push(piece);
    }
    parts
        .into_par_iter()
        .enumerate()
        .for_each(|(ci, mut slots)| {
            let mut at = vec![0usize; k];
            for j in rows(ci) {
                for (o, &i) in row(j).iter().enumerate() {
                    if i != EMPTY {
                        let (ins, outs) = &mut slots[o];
                        ins[at[o]] = i;
                        outs[at[o]] = j as u32;
                        at[o] += 1;
                    }
                }
            }
        });
    KernelMap {
        kernel_size,
        input,
        output,
        ptr,
        n_in,
        n_out,
    }
}

/// A stride-1 ("submanifold") convolution of odd `kernel_size` on one voxel set.
pub fn submanifold(coords: &[Coord], table: &CoordTable, kernel_size: usize) -> Result<KernelMap> {
    let offsets = kernel_offsets(kernel_size)?;
    Ok(build(table, coords.len(), coords, &offsets, 1, kernel_size))
}

/// The stride-2, kernel-3 convolution from `fine` (indexed by `fine_table`) to `coarse`.
pub fn strided(fine: &[Coord], fine_table: &CoordTable, coarse: &[Coord]) -> KernelMap {
    let offsets = kernel_offsets(3).expect("3 is a valid kernel size");
    build(fine_table, fine.len(), coarse, &offsets, 2, 3)
}

/// The stride-2 parents `floor(c / 2)` of a voxel set: `(coarse voxels sorted
/// lexicographically, parent index of each fine voxel)`. Sorting makes every coarser level
/// independent of the input order.
pub fn downsample(fine: &[Coord]) -> (Vec<Coord>, Vec<u32>) {
    let parents: Vec<Coord> = fine
        .par_iter()
        .map(|c| [c[0] >> 1, c[1] >> 1, c[2] >> 1])
        .collect();
    let mut coarse = parents.clone();
    coarse.par_sort_unstable();
    coarse.dedup();
    let parent = parents
        .par_iter()
        .map(|p| coarse.binary_search(p).expect("every parent is present") as u32)
        .collect();
    (coarse, parent)
}

/// 64-bit words per voxel of an occupancy mask of `kernel_size³` offsets.
pub fn occupancy_words(kernel_size: usize) -> usize {
    kernel_size.pow(3).div_ceil(64)
}

/// The neighbourhood occupancy of every voxel: bit `k` of voxel `v` (word `k / 64`) is set
/// when `coords[v] + offset_k` is a voxel, offsets in weight-slot order. This is all a
/// convolution of a constant input needs (FCGF's first layer: `Σ_k occupied W[k]`), in
/// `⌈K/64⌉` words per voxel instead of one index pair per neighbour. Built by a column
/// sweep ([`Columns::occupancy`]), with no hash probe.
pub fn occupancy(coords: &[Coord], kernel_size: usize) -> Result<Vec<u64>> {
    kernel_offsets(kernel_size)?; // checks the size
    Ok(Columns::new(coords)?.occupancy(kernel_size))
}

/// The stride-1 map of odd `kernel_size` on a voxel set sorted into `columns`: the same
/// map as [`submanifold`], from a column sweep instead of `k³` hash probes per voxel.
/// Holds a `k³` table per voxel while it runs, so it is meant for small kernels.
pub fn submanifold_columns(columns: &Columns, kernel_size: usize) -> Result<KernelMap> {
    kernel_offsets(kernel_size)?; // checks the size
    let table = columns.neighbours_table(columns, 1, kernel_size);
    Ok(from_table(
        columns.len(),
        kernel_size,
        &table,
        Some(&columns.rank),
    ))
}

/// The stride-2 kernel-3 map from `fine` to `coarse` (the voxels `floor(c / 2)` of
/// `fine`, or any voxel set), both sorted into columns: the same map as [`strided`].
pub fn strided_columns(fine: &Columns, coarse: &Columns) -> KernelMap {
    let table = coarse.neighbours_table(fine, 2, 3);
    from_table(fine.len(), 3, &table, Some(&coarse.rank))
}

/// One cloud's kernel map as int64 vectors (the binding's form): pairs grouped by offset.
#[derive(Debug, Clone, Copy)]
pub struct GroupedRef<'a> {
    pub input: &'a [i64],
    pub output: &'a [i64],
    pub ptr: &'a [i64],
}

/// Concatenates per-cloud maps into one batched map: input indices shifted by `in_off[b]`,
/// outputs by `out_off[b]`, offset `k` holding every cloud's pairs of `k` in cloud order
/// (so within an offset, outputs stay sorted when each cloud's were). Returns
/// `(input, output, ptr)`. Parallel over offsets; no sort.
pub fn concat_grouped(
    parts: &[GroupedRef<'_>],
    in_off: &[i64],
    out_off: &[i64],
) -> Result<(Vec<i64>, Vec<i64>, Vec<i64>)> {
    let Some(first) = parts.first() else {
        return invalid("concat_grouped needs at least one map");
    };
    let k = first.ptr.len().saturating_sub(1);
    if in_off.len() != parts.len() || out_off.len() != parts.len() {
        return invalid("one input and one output offset per map");
    }
    for (b, m) in parts.iter().enumerate() {
        let p = m.input.len();
        let ok = m.ptr.len() == k + 1
            && m.output.len() == p
            && m.ptr[0] == 0
            && m.ptr[k] == p as i64
            && m.ptr.windows(2).all(|w| w[0] <= w[1]);
        if k == 0 || !ok {
            return invalid(format!(
                "map {b}: ptr must rise from 0 to its pair count over {k} offsets, like map 0"
            ));
        }
    }
    let mut ptr = vec![0i64; k + 1];
    for o in 0..k {
        let n: i64 = parts.iter().map(|m| m.ptr[o + 1] - m.ptr[o]).sum();
        ptr[o + 1] = ptr[o] + n;
    }
    let total = ptr[k] as usize;
    let mut input = vec![0i64; total];
    let mut output = vec![0i64; total];
    let bounds: Vec<usize> = ptr.iter().map(|&v| v as usize).collect();
    let ins = split_ranges(&mut input, &bounds);
    let outs = split_ranges(&mut output, &bounds);
    ins.into_par_iter()
        .zip(outs.into_par_iter())
        .enumerate()
        .for_each(|(o, (di, dout))| {
            let mut at = 0;
            for (b, m) in parts.iter().enumerate() {
                let (s, e) = (m.ptr[o] as usize, m.ptr[o + 1] as usize);
                for q in s..e {
                    di[at] = m.input[q] + in_off[b];
                    dout[at] = m.output[q] + out_off[b];
                    at += 1;
                }
            }
        });
    Ok((input, output, ptr))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(fine: &[Coord], out: &[Coord], ks: usize, scale: i32) -> Vec<Vec<[u32; 2]>> {
        kernel_offsets(ks)
            .unwrap()
            .iter()
            .map(|d| {
                let mut v = Vec::new();
                for (j, o) in out.iter().enumerate() {
                    let q = [
                        o[0] * scale + d[0],
                        o[1] * scale + d[1],
                        o[2] * scale + d[2],
                    ];
                    if let Some(i) = fine.iter().position(|c| *c == q) {
                        v.push([i as u32, j as u32]);
                    }
                }
                v
            })
            .collect()
    }

    fn grouped(m: &KernelMap) -> Vec<Vec<[u32; 2]>> {
        m.ptr
            .windows(2)
            .map(|w| (w[0]..w[1]).map(|p| [m.input[p], m.output[p]]).collect())
            .collect()
    }

    fn cloud(n: usize, side: i32, seed: u64) -> Vec<Coord> {
        let mut rng = crate::rng::SplitMix64::new(seed);
        let mut v: Vec<Coord> = (0..n)
            .map(|_| {
                let mut c = [0; 3];
                for x in &mut c {
                    *x = (rng.next_u64() % side as u64) as i32 - side / 2;
                }
                c
            })
            .collect();
        v.sort();
        v.dedup();
        // A fixed shuffle so that input order is not sorted.
        v.reverse();
        v
    }

    #[test]
    fn submanifold_matches_brute_force() {
        let c = cloud(3000, 20, 1);
        let t = CoordTable::new(&c).unwrap();
        for ks in [1, 3, 5] {
            let m = submanifold(&c, &t, ks).unwrap();
            assert_eq!(grouped(&m), brute(&c, &c, ks, 1));
            let center = ks.pow(3) / 2;
            assert_eq!(m.ptr[center + 1] - m.ptr[center], c.len());
        }
    }

    #[test]
    fn strided_matches_brute_force_and_parents() {
        let c = cloud(2000, 16, 2);
        let t = CoordTable::new(&c).unwrap();
        let (coarse, parent) = downsample(&c);
        assert!(coarse.windows(2).all(|w| w[0] < w[1]));
        for (f, &p) in c.iter().zip(&parent) {
            assert_eq!(coarse[p as usize], [f[0] >> 1, f[1] >> 1, f[2] >> 1]);
        }
        let m = strided(&c, &t, &coarse);
        assert_eq!(grouped(&m), brute(&c, &coarse, 3, 2));
    }

    #[test]
    fn same_maps_on_any_thread_count() {
        let c = cloud(20000, 60, 3);
        let t = CoordTable::new(&c).unwrap();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let a = one.install(|| submanifold(&c, &t, 5).unwrap());
        let b = four.install(|| submanifold(&c, &t, 5).unwrap());
        assert_eq!(a, b);
    }

    /// The occupancy mask a kernel map implies.
    fn mask_of(m: &KernelMap) -> Vec<u64> {
        let words = occupancy_words(m.kernel_size);
        let mut want = vec![0u64; m.n_out * words];
        for k in 0..m.volume() {
            for p in m.ptr[k]..m.ptr[k + 1] {
                want[m.output[p] as usize * words + k / 64] |= 1 << (k % 64);
            }
        }
        want
    }

    #[test]
    fn occupancy_matches_the_kernel_map() {
        for (ks, seed) in [(3, 1u64), (5, 2), (7, 3), (1, 4), (9, 5), (11, 6)] {
            let c = cloud(3000, 24, seed);
            let table = CoordTable::new(&c).unwrap();
            let m = submanifold(&c, &table, ks).unwrap();
            assert_eq!(occupancy(&c, ks).unwrap(), mask_of(&m), "kernel {ks}");
        }
        // Columns whose voxels lie far apart in z: too sparse for bitmaps, so the merge of
        // sorted runs builds the mask. Columns a few words tall (windows across words) among
        // a dense cloud: bitmaps.
        let column = |far: i32| -> Vec<Coord> {
            (0..60)
                .flat_map(|i| [-70, 0, 3, 4, 61, 66, far].map(|z| [i % 8, i / 8, z + i]))
                .collect()
        };
        let tall = column(1 << 20);
        let mixed: Vec<Coord> = column(190).into_iter().chain(cloud(2000, 12, 7)).collect();
        for c in [tall, mixed] {
            let mut c = c;
            c.sort();
            c.dedup();
            let table = CoordTable::new(&c).unwrap();
            for ks in [3, 7] {
                let m = submanifold(&c, &table, ks).unwrap();
                assert_eq!(occupancy(&c, ks).unwrap(), mask_of(&m), "kernel {ks}");
            }
        }
        assert!(occupancy(&[[0, 0, 0], [0, 0, 0]], 3).is_err());
        assert!(occupancy(&[[0, 0, 1 << 29]], 3).is_err());
        assert!(occupancy(&[[0, 0, 0]], 4).is_err());
    }

    /// A surface-like voxel set (a sphere shell), shuffled: what scans look like.
    fn shell(n: i32, seed: u64) -> Vec<Coord> {
        let mut v = Vec::new();
        for x in -n..=n {
            for y in -n..=n {
                for z in -n..=n {
                    let d = ((x * x + y * y + z * z) as f64).sqrt();
                    if (d - n as f64 + 1.0).abs() < 1.0 {
                        v.push([x, y, z]);
                    }
                }
            }
        }
        let mut rng = crate::rng::SplitMix64::new(seed);
        for i in (1..v.len()).rev() {
            v.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        v
    }

    #[test]
    fn column_sweeps_give_the_hash_maps() {
        let clouds = [
            cloud(3000, 20, 5),
            cloud(4000, 40, 6),
            shell(14, 7),
            shell(5, 8),
        ];
        for c in &clouds {
            let cols = Columns::new(c).unwrap();
            let t = CoordTable::new(c).unwrap();
            for ks in [1, 3, 5, 7] {
                assert_eq!(
                    submanifold_columns(&cols, ks).unwrap(),
                    submanifold(c, &t, ks).unwrap()
                );
            }
            let (coarse, _) = downsample(c);
            let m = strided_columns(&cols, &Columns::new(&coarse).unwrap());
            assert_eq!(m, strided(c, &t, &coarse));
            assert_eq!(grouped(&m), brute(c, &coarse, 3, 2));
        }
        // Negative coordinates, a single voxel, one column.
        for c in [
            vec![[-3, -7, 2]],
            (0..9).map(|z| [1, -1, z * 2 - 5]).collect(),
        ] {
            let cols = Columns::new(&c).unwrap();
            let t = CoordTable::new(&c).unwrap();
            assert_eq!(
                submanifold_columns(&cols, 3).unwrap(),
                submanifold(&c, &t, 3).unwrap()
            );
            assert_eq!(
                occupancy(&c, 5).unwrap().len(),
                c.len() * occupancy_words(5)
            );
        }
    }

    #[test]
    fn column_sweeps_are_the_same_on_any_thread_count() {
        let c = cloud(20000, 60, 9);
        let pool = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
        };
        let run = |n: usize| {
            pool(n).install(|| {
                let cols = Columns::new(&c).unwrap();
                let (coarse, _) = downsample(&c);
                let down = strided_columns(&cols, &Columns::new(&coarse).unwrap());
                (
                    cols.occupancy(7),
                    submanifold_columns(&cols, 3).unwrap(),
                    down,
                )
            })
        };
        assert_eq!(run(1), run(4));
    }

    #[test]
    fn columns_reject_duplicates_and_far_coordinates() {
        let e = Columns::new(&[[1, 2, 3], [0, 0, 0], [1, 2, 3]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("rows 0 and 2"), "{e}");
        // Three copies among many voxels: the two lowest rows, on any thread count.
        let mut c = cloud(5000, 40, 10);
        c[1] = c[4000];
        c[4] = c[4000];
        for threads in [1, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let e = pool.install(|| Columns::new(&c).unwrap_err().to_string());
            assert!(e.contains("rows 1 and 4 are both"), "{e}");
        }
        assert!(Columns::new(&[[0, COORD_RANGE, 0]]).is_err());
        let none = Columns::new(&[]).unwrap();
        assert!(none.is_empty() && none.occupancy(3).is_empty());
        let m = submanifold_columns(&none, 3).unwrap();
        assert_eq!((m.num_pairs(), m.ptr.len(), m.n_out), (0, 28, 0));
    }

    #[test]
    fn concat_keeps_offsets_grouped_and_clouds_in_order() {
        let a = GroupedRef {
            input: &[0, 1, 1],
            output: &[0, 0, 1],
            ptr: &[0, 2, 3],
        };
        let b = GroupedRef {
            input: &[0, 0],
            output: &[0, 1],
            ptr: &[0, 0, 2],
        };
        let (i, o, p) = concat_grouped(&[a, b], &[0, 2], &[0, 2]).unwrap();
        assert_eq!(p, vec![0, 2, 5]);
        assert_eq!(i, vec![0, 1, 1, 2, 2]);
        assert_eq!(o, vec![0, 0, 1, 2, 3]);
        let bad = GroupedRef {
            input: &[0],
            output: &[0],
            ptr: &[0, 1],
        };
        assert!(concat_grouped(&[a, bad], &[0, 2], &[0, 2]).is_err());
        assert!(concat_grouped(&[a], &[0, 2], &[0]).is_err());
        assert!(concat_grouped(&[], &[], &[]).is_err());
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(kernel_offsets(4).is_err());
        assert!(kernel_offsets(17).is_err());
        let dup = vec![[1, 2, 3], [0, 0, 0], [1, 2, 3]];
        let e = CoordTable::new(&dup).unwrap_err().to_string();
        assert!(e.contains("rows 0 and 2"), "{e}");
    }

    #[test]
    fn coordinates_out_of_range_are_an_error() {
        let c = vec![[COORD_RANGE - 1, -COORD_RANGE + 1, 0], [COORD_RANGE, 0, 0]];
        assert!(CoordTable::new(&c[..1]).is_ok());
        let e = CoordTable::new(&c).unwrap_err().to_string();
        assert!(e.contains("row 1"), "{e}");
    }
}
