//! A voxel set sorted by `(x, y, z)` and cut into `(x, y)` columns, and the neighbourhood
//! sweeps that run on it: the occupancy mask of the first convolution, and the neighbour
//! tables of the stride-1 and stride-2 kernel maps.
//!
//! A voxel's neighbours at `(dx, dy, ·)` all lie in one column, and the columns within
//! `r` of a column in `x` and `y` are, for each `dx`, one run of consecutive columns. So a
//! block of columns, taken in order, finds its neighbouring columns with `k` cursors that
//! only move forward, and reads each neighbouring column's `z` run with a pointer that only
//! moves forward too: no hash probe at all, where a hash table needs one per voxel and
//! offset (`k³` random reads per voxel). The occupancy mask reads a neighbouring column's
//! `dz` bits off a per-column bitmap instead, where the columns are dense enough in `z`.

use crate::error::{invalid, Result};
use crate::kernel_map::{occupancy_words, split_ranges, Coord, COORD_RANGE};
use rayon::prelude::*;

/// Voxels per block of whole columns: one rayon task each.
const BLOCK: usize = 512;
/// No voxel (a missing neighbour).
pub const NONE: u32 = u32::MAX;

/// A voxel set in `(x, y, z)` order, cut into `(x, y)` columns.
#[derive(Debug, Clone)]
pub struct Columns {
    /// Sorted position -> voxel index.
    pub order: Vec<u32>,
    /// Voxel index -> sorted position.
    pub rank: Vec<u32>,
    /// `z` of each sorted position.
    zs: Vec<i32>,
    /// `(x, y)` of each column, ascending.
    heads: Vec<[i32; 2]>,
    /// Column `c` holds sorted positions `starts[c]..starts[c + 1]`.
    starts: Vec<usize>,
}

impl Columns {
    /// Sorts `coords` (unique voxel coordinates within ±2^29) into columns.
    pub fn new(coords: &[Coord]) -> Result<Self> {
        let n = coords.len();
        if n >= NONE as usize {
            return invalid(format!("too many voxels: {n}"));
        }
        if let Some(c) = coords
            .iter()
            .find(|c| c.iter().any(|x| x.abs() >= COORD_RANGE))
        {
            return invalid(format!(
                "voxel coordinates must lie within ±2^29, got {c:?}"
            ));
        }
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.par_sort_unstable_by_key(|&i| coords[i as usize]);
        if let Some(w) = order
            .windows(2)
            .find(|w| coords[w[0] as usize] == coords[w[1] as usize])
        {
            // The two lowest rows holding that voxel, whatever order the sort left them in.
            let c = coords[w[0] as usize];
            let mut rows = (0..n).filter(|&i| coords[i] == c);
            let (a, b) = (rows.next().unwrap_or(0), rows.next().unwrap_or(0));
            return invalid(format!(
                "voxel coordinates must be unique: rows {a} and {b} are both {c:?}"
            ));
        }
        let mut rank = vec![0u32; n];
        let mut zs = Vec::with_capacity(n);
        let mut heads: Vec<[i32; 2]> = Vec::new();
        let mut starts = Vec::new();
        for (s, &i) in order.iter().enumerate() {
            let c = coords[i as usize];
            rank[i as usize] = s as u32;
            zs.push(c[2]);
            if heads.last() != Some(&[c[0], c[1]]) {
                heads.push([c[0], c[1]]);
                starts.push(s);
            }
        }
        starts.push(n);
        Ok(Self {
            order,
            rank,
            zs,
            heads,
            starts,
        })
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The `z` run of column `c`, ascending.
    fn run(&self, c: usize) -> &[i32] {
        &self.zs[self.starts[c]..self.starts[c + 1]]
    }

    /// Blocks of whole columns of about [`BLOCK`] voxels: `(first column, end column)`.
    fn blocks(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut c0 = 0;
        for c in 1..=self.heads.len() {
            if c == self.heads.len() || self.starts[c] - self.starts[c0] >= BLOCK {
                out.push((c0, c));
                c0 = c;
            }
        }
        out
    }

    /// Sorted-position bounds of `blocks`, scaled by `per` (items per voxel).
    fn bounds(&self, blocks: &[(usize, usize)], per: usize) -> Vec<usize> {
        let mut b: Vec<usize> = blocks
            .iter()
            .map(|&(c0, _)| self.starts[c0] * per)
            .collect();
        b.push(self.len() * per);
        b
    }

    /// Cursors for a block of outputs starting at `(x, y)`: per `dx ∈ [-r, r]`, the first
    /// column at or after `(x + dx, y - r)`.
    fn cursors(&self, [x, y]: [i32; 2], r: i32) -> Vec<usize> {
        (-r..=r)
            .map(|dx| self.heads.partition_point(|h| *h < [x + dx, y - r]))
            .collect()
    }

    /// The columns within `r` of `(x, y)` in `x` and `y`, as `(dx + r, dy + r, column)`,
    /// into `near`. Calls must come in ascending `(x, y)` with the same `cursors`.
    fn near(&self, [x, y]: [i32; 2], r: i32, cursors: &mut [usize], near: &mut Vec<[usize; 3]>) {
        near.clear();
        for (a, cur) in cursors.iter_mut().enumerate() {
            let nx = x + a as i32 - r;
            let lo = [nx, y - r];
            while *cur < self.heads.len() && self.heads[*cur] < lo {
                *cur += 1;
            }
            let mut nc = *cur;
            while nc < self.heads.len() && self.heads[nc][0] == nx && self.heads[nc][1] <= y + r {
                near.push([a, (self.heads[nc][1] - y + r) as usize, nc]);
                nc += 1;
            }
        }
    }

    /// For the output columns `c0..c1` of `self`, read from `inputs` at `scale · coordinate`
    /// through a kernel of side `k`: calls `visit(c, q0, base, nc)` for every output column
    /// `c` (its first voxel at sorted position `first + q0`) and every input column `nc`
    /// within reach, `base` being the weight slot of their `(dx, dy)` at `dz = -k/2`. Per
    /// output column the input columns come in slot order.
    #[inline(always)]
    fn walk(
        &self,
        inputs: &Columns,
        scale: i32,
        (c0, c1): (usize, usize),
        k: usize,
        mut visit: impl FnMut(usize, usize, usize, usize),
    ) {
        let r = (k / 2) as i32;
        let scaled = |[x, y]: [i32; 2]| [x * scale, y * scale];
        let mut cursors = inputs.cursors(scaled(self.heads[c0]), r);
        let mut near = Vec::with_capacity(k * k);
        for c in c0..c1 {
            inputs.near(scaled(self.heads[c]), r, &mut cursors, &mut near);
            for &[a, b, nc] in &near {
                visit(c, self.starts[c] - self.starts[c0], (a * k + b) * k, nc);
            }
        }
    }

    /// [`Columns::walk`] down to the voxels: calls `visit(q, base, at, zs, p)` for every
    /// output voxel (sorted position `first + q`, scaled `z` = `at`) and every input column
    /// within reach that holds a voxel within `at ± k/2`, with `zs` those `z`s (ascending;
    /// the first at sorted position `p` of `inputs`).
    #[inline(always)]
    fn sweep(
        &self,
        inputs: &Columns,
        scale: i32,
        block: (usize, usize),
        k: usize,
        mut visit: impl FnMut(usize, usize, i32, &[i32], usize),
    ) {
        let r = (k / 2) as i32;
        self.walk(inputs, scale, block, k, |c, q0, base, nc| {
            let (other, p0) = (inputs.run(nc), inputs.starts[nc]);
            let mut lo = 0;
            for (q, &z) in self.run(c).iter().enumerate() {
                let at = z * scale;
                while lo < other.len() && other[lo] < at - r {
                    lo += 1;
                }
                let mut hi = lo;
                while hi < other.len() && other[hi] <= at + r {
                    hi += 1;
                }
                if hi > lo {
                    visit(q0 + q, base, at, &other[lo..hi], p0 + lo);
                }
            }
        });
    }

    /// The occupancy mask of kernel side `k` (see [`crate::kernel_map::occupancy`]), rows
    /// in voxel order.
    pub fn occupancy(&self, k: usize) -> Vec<u64> {
        let (words, r) = (occupancy_words(k), (k / 2) as i32);
        let blocks = self.blocks();
        let mut sorted = vec![0u64; self.len() * words];
        let mut parts = split_ranges(&mut sorted, &self.bounds(&blocks, words));
        // (A window longer than the bitmaps' padding cannot be read off them.)
        let zbits = (k as i32 <= PAD).then(|| ZBits::new(self)).flatten();
        parts
            .par_iter_mut()
            .zip(blocks.par_iter())
            .for_each(|(out, &block)| match &zbits {
                Some(bits) => self.occupancy_bits(bits, block, k, out),
                // Columns too sparse for bitmaps: from the merge of the sorted runs.
                None => self.sweep(self, 1, block, k, |q, base, at, zs, _| {
                    let mask = zs.iter().fold(0u64, |m, &z| m | 1 << (z - at + r));
                    or_slots(&mut out[q * words..(q + 1) * words], base, mask, k);
                }),
            });
        self.to_voxel_order(&sorted, words)
    }

    /// A block's occupancy rows from the columns' bitmaps: per voxel and neighbouring
    /// column, the column's `dz` bits in one read.
    fn occupancy_bits(&self, bits: &ZBits, block: (usize, usize), k: usize, out: &mut [u64]) {
        let (words, r) = (occupancy_words(k), (k / 2) as i32);
        self.walk(self, 1, block, k, |c, q0, base, nc| {
            let rows = out[q0 * words..].chunks_exact_mut(words);
            for (row, &z) in rows.zip(self.run(c)) {
                or_slots(row, base, bits.window(nc, z - r, k), k);
            }
        });
    }

    /// `table[s * k³ + slot]`, `s` a sorted position of `self`: the voxel of `inputs` at
    /// kernel offset `slot` of `scale ·` that voxel, or [`NONE`].
    pub fn neighbours_table(&self, inputs: &Columns, scale: i32, k: usize) -> Vec<u32> {
        let volume = k.pow(3);
        let r = (k / 2) as i32;
        let blocks = self.blocks();
        let mut sorted = vec![NONE; self.len() * volume];
        let mut parts = split_ranges(&mut sorted, &self.bounds(&blocks, volume));
        parts
            .par_iter_mut()
            .zip(blocks.par_iter())
            .for_each(|(out, &block)| {
                self.sweep(inputs, scale, block, k, |q, base, at, zs, p| {
                    for (i, &z) in zs.iter().enumerate() {
                        let slot = base + (z - at + r) as usize;
                        out[q * volume + slot] = inputs.order[p + i];
                    }
                });
            });
        sorted
    }

    /// Rows of `per` items from sorted order to voxel order.
    fn to_voxel_order<T: Copy + Default + Send + Sync>(&self, sorted: &[T], per: usize) -> Vec<T> {
        let mut out = vec![T::default(); self.len() * per];
        out.par_chunks_mut(per.max(1))
            .zip(self.rank.par_iter())
            .for_each(|(row, &s)| {
                let s = s as usize;
                row.copy_from_slice(&sorted[s * per..(s + 1) * per]);
            });
        out
    }
}

/// ORs `mask` (`k` bits: a column's `dz` run, consecutive slots) into a mask row at slot
/// `base`: one word, or two where the run crosses a word boundary.
#[inline(always)]
fn or_slots(row: &mut [u64], base: usize, mask: u64, k: usize) {
    let (w, shift) = (base / 64, base % 64);
    row[w] |= mask << shift;
    if shift + k > 64 {
        row[w + 1] |= mask >> (64 - shift);
    }
}

/// Spare bits on either side of a column's bitmap: a kernel window (at most 15 bits) that
/// reaches the column starts and ends within them.
const PAD: i32 = 16;

/// Every column's `z`s as a bitmap: bit `z - base[c]` of the words from `at[c]`, with
/// [`PAD`] spare bits below the lowest `z` and above the highest, and one spare word.
struct ZBits {
    words: Vec<u64>,
    at: Vec<usize>,
    base: Vec<i32>,
    top: Vec<i32>,
}

impl ZBits {
    /// `None` when the bitmaps would outgrow a few words per voxel (columns whose voxels
    /// lie far apart in `z`): the merge of sorted runs serves those.
    fn new(cols: &Columns) -> Option<Self> {
        let n = cols.heads.len();
        let (mut at, mut base, mut top) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        let mut total = 0usize;
        for c in 0..n {
            let run = cols.run(c);
            let (lo, hi) = (run[0], run[run.len() - 1]);
            at.push(total);
            base.push(lo - PAD);
            top.push(hi);
            total += ((hi - lo + 2 * PAD + 1) as usize).div_ceil(64) + 1;
            if total > 4 * (cols.len() + n) {
                return None;
            }
        }
        let mut words = vec![0u64; total];
        for c in 0..n {
            for &z in cols.run(c) {
                let bit = (z - base[c]) as usize;
                words[at[c] + bit / 64] |= 1 << (bit % 64);
            }
        }
        Some(Self {
            words,
            at,
            base,
            top,
        })
    }

    /// Bits `lo .. lo + k` of column `c` (bit `i` = a voxel at `z = lo + i`), without a
    /// branch: a window that misses the column is moved into its padding, which is zero.
    #[inline(always)]
    fn window(&self, c: usize, lo: i32, k: usize) -> u64 {
        // In the padding: bits 0 .. PAD (k <= PAD), and from `top + 1` on (PAD bits and
        // the spare word). A window that reaches the column starts within 0 ..= top + 1.
        let off = (lo - self.base[c]).clamp(0, self.top[c] - self.base[c] + 1) as usize;
        let w = self.at[c] + off / 64;
        let pair = (self.words[w + 1] as u128) << 64 | self.words[w] as u128;
        (pair >> (off % 64)) as u64 & ((1u64 << k) - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 60 columns, each with voxels at these `z`s (shifted by the column's index).
    fn columns_at(zs: &[i32]) -> Columns {
        let c: Vec<Coord> = (0..60)
            .flat_map(|i| zs.iter().map(move |&z| [i % 8, i / 8, z + i]))
            .collect();
        Columns::new(&c).unwrap()
    }

    #[test]
    fn bitmap_windows_read_the_columns() {
        let zs = [-70, 0, 3, 4, 61, 66, 190];
        let cols = columns_at(&zs);
        let bits = ZBits::new(&cols).expect("columns a few words tall");
        for c in 0..cols.heads.len() {
            let run = cols.run(c);
            for k in [1, 3, 7, 15] {
                for lo in run[0] - 20..run[run.len() - 1] + 20 {
                    let want = run
                        .iter()
                        .filter(|&&z| z >= lo && z < lo + k as i32)
                        .fold(0u64, |m, &z| m | 1 << (z - lo));
                    assert_eq!(bits.window(c, lo, k), want, "column {c}, lo {lo}, k {k}");
                }
            }
        }
        // Voxels 2^20 apart in one column: no bitmaps.
        assert!(ZBits::new(&columns_at(&[0, 3, 1 << 20])).is_none());
    }
}
