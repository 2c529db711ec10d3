//! Cell-batched neighbour sums in SIMD lanes.
//!
//! The particles of one grid cell share their neighbour candidates: the particles of the
//! 3 × 3 × 3 block of cells around it. A pass packs those candidates once per cell into
//! columns of [`LANES`]-wide blocks ([`Packed`]), then every particle of the cell runs its sum
//! over the packed columns eight candidates at a time in SIMD vectors. The inner loop has no
//! branch and no index indirection: the distance test is the kernel's own zero outside its
//! support, both pieces of the kernel are computed and one selected, and the padding lanes of
//! the last block lie so far away that every kernel is zero there.
//!
//! Each particle's sum is accumulated in `LANES` partial sums that are added in a fixed order
//! at the end. The candidates' order is the grid's, so the result is the same whatever the
//! number of threads or the way the particles were split between them.

use crate::grid::{CellCoord, Grid};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Width of a lane block: 8 `f32`, one AVX register (two SSE ones).
pub const LANES: usize = 8;

/// One block of a packed column: eight `f32` in a SIMD vector of the `wide` crate, which
/// compiles to the widest instructions the target has and to plain code where it has none.
pub type Lane = wide::f32x8;

/// A coordinate of padding lanes: far enough from any particle that every kernel vanishes,
/// small enough that squared distances stay finite in `f32`.
const FAR: f32 = 1.0e18;

/// Neighbour candidates packed column by column: columns 0–2 hold positions, the rest the
/// attributes a pass needs (mass, velocity, pressure term, …). Reused from cell to cell and
/// from step to step, so packing allocates only while the largest block seen so far grows.
/// The caller remembers which cell is packed: cell indices change from step to step.
#[derive(Clone, Debug)]
pub struct Packed<const K: usize> {
    cols: [Vec<Lane>; K],
    len: usize,
}

impl<const K: usize> Default for Packed<K> {
    fn default() -> Self {
        Self {
            cols: std::array::from_fn(|_| Vec::new()),
            len: 0,
        }
    }
}

impl<const K: usize> Packed<K> {
    /// Makes room for up to `n` candidates, to be written with [`Packed::set`] at indices
    /// `0, 1, …` and closed with [`Packed::finish`].
    #[inline]
    pub fn start(&mut self, n: usize) {
        let blocks = n.div_ceil(LANES);
        for c in &mut self.cols {
            c.resize(blocks, Lane::ZERO);
        }
        self.len = 0;
    }

    /// Writes candidate `index`: `[x, y, z, attributes…]`.
    #[inline(always)]
    pub fn set(&mut self, index: usize, values: [f32; K]) {
        let (block, lane) = (index / LANES, index % LANES);
        for (c, v) in self.cols.iter_mut().zip(values) {
            c[block].as_mut_array()[lane] = v;
        }
    }

    /// Closes the packing after `len` candidates were written: drops the unused blocks and
    /// pads the rest of the last one, the first three columns (a position) far away and the
    /// others with 0.
    #[inline]
    pub fn finish(&mut self, len: usize) {
        self.finish_padded(len, 3);
    }

    /// [`Packed::finish`] for columns that hold no position: every one padded with 0, so that
    /// values computed from them in padding lanes stay finite (velocities at the padding's
    /// far coordinate times a large viscosity once overflowed to NaN).
    #[inline]
    pub fn finish_zeroed(&mut self, len: usize) {
        self.finish_padded(len, 0);
    }

    /// Drops the unused blocks and pads the last one: the first `far` columns at `FAR`, the
    /// others with 0.
    #[inline]
    fn finish_padded(&mut self, len: usize, far: usize) {
        let blocks = len.div_ceil(LANES);
        for (k, c) in self.cols.iter_mut().enumerate() {
            c.truncate(blocks);
            if let Some(last) = c.last_mut() {
                let pad = if k < far { FAR } else { 0.0 };
                last.as_mut_array()[len - (blocks - 1) * LANES..].fill(pad);
            }
        }
        self.len = len;
    }

    /// The columns as flat `f32` slices, for writers of whole blocks ([`compress`]).
    #[inline(always)]
    fn flat_mut(&mut self) -> [&mut [f32]; K] {
        self.cols
            .each_mut()
            .map(|c| bytemuck::cast_slice_mut::<Lane, f32>(c))
    }

    /// Column `k`, in whole lanes (the tail of the last one is padding).
    #[inline(always)]
    pub fn col(&self, k: usize) -> &[Lane] {
        &self.cols[k]
    }

    /// Number of candidates packed.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is packed.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// The box of a grid cell grown by the support radius `h`: a candidate outside it is
/// farther than `h` from every point of the cell, so all its kernels there are zero and
/// packing may skip it — about a quarter of the 3 × 3 × 3 block. The cell is widened by
/// `10⁻³h` plus a few ulps of its coordinates, so that rounding in the cell assignment
/// (`⌊x/h⌋`) can never drop a neighbour.
#[derive(Clone, Copy, Debug)]
pub struct CellReach {
    lo: Vector3<f32>,
    hi: Vector3<f32>,
    h2: f32,
}

impl CellReach {
    /// The reach of the cell with coordinates `coord` in a grid of cell size `h`.
    pub fn new(coord: CellCoord, h: f32) -> Self {
        let lo = Vector3::new(coord[0] as f32, coord[1] as f32, coord[2] as f32) * h;
        let hi = lo.add_scalar(h);
        let slack = (lo.abs().sup(&hi.abs()) * 4.0e-7).add_scalar(1.0e-3 * h);
        Self {
            lo: lo - slack,
            hi: hi + slack,
            h2: h * h,
        }
    }

    /// Whether `x` is within `h` of the cell.
    #[inline(always)]
    pub fn holds(&self, x: &Vector3<f32>) -> bool {
        let d = (self.lo - x).sup(&(x - self.hi)).sup(&Vector3::zeros());
        d.norm_squared() < self.h2
    }

    /// [`CellReach::holds`] for eight points at once: bit `l` is set when lane `l` holds.
    #[inline(always)]
    pub fn holds_lanes(&self, x: Lane, y: Lane, z: Lane) -> u32 {
        let d = |v: Lane, a: usize| {
            (Lane::splat(self.lo[a]) - v)
                .max(v - Lane::splat(self.hi[a]))
                .max(Lane::ZERO)
        };
        let (dx, dy, dz) = (d(x, 0), d(y, 1), d(z, 2));
        (dx * dx + dy * dy + dz * dz)
            .simd_lt(Lane::splat(self.h2))
            .to_bitmask()
    }
}

/// `K` attributes of the points of a grid, column by column in the grid's order (the
/// points of a cell are then contiguous), with one block of padding at the end: the
/// candidates of a block of cells are read and kept eight at a time
/// ([`GridColumns::pack_reach`]) instead of one by one. Columns 0–2 are positions.
#[derive(Clone, Debug)]
pub struct GridColumns<const K: usize> {
    cols: [Vec<f32>; K],
}

impl<const K: usize> Default for GridColumns<K> {
    fn default() -> Self {
        Self {
            cols: std::array::from_fn(|_| Vec::new()),
        }
    }
}

impl<const K: usize> GridColumns<K> {
    /// Fills the columns with `values(i)` for every point `i` of `grid`, in the grid's order.
    /// Reuses the columns' memory from call to call. All columns are written in one parallel
    /// pass (a pass per column took twice as long for the diffuse pass's six).
    pub fn gather(&mut self, grid: &Grid, values: impl Fn(usize) -> [f32; K] + Sync) {
        /// The columns' starts, written at disjoint indices by the tasks below.
        struct Starts<const K: usize>([*mut f32; K]);
        // SAFETY: every index is written by one task only, and the columns outlive them.
        unsafe impl<const K: usize> Sync for Starts<K> {}
        let n = grid.len();
        let order = grid.order();
        for col in &mut self.cols {
            // Every value before the padding is written below.
            col.resize(n + LANES, 0.0);
            col[n..].fill(0.0);
        }
        let starts = Starts(self.cols.each_mut().map(|c| c.as_mut_ptr()));
        let starts = &starts;
        (0..n).into_par_iter().with_min_len(4096).for_each(|k| {
            let v = values(order.map_or(k, |o| o[k] as usize));
            for (p, v) in starts.0.iter().zip(v) {
                // SAFETY: `k < n ≤` every column's length, and no other task writes `k`.
                unsafe { p.add(k).write(v) };
            }
        });
    }

    /// The attributes of the points `s..s + LANES` in the grid's order, one lane a column
    /// (past the last point, the padding block, zeros).
    ///
    /// # Panics
    /// If `s` lies past the last point.
    #[inline(always)]
    pub fn lanes_at(&self, s: usize) -> [Lane; K] {
        std::array::from_fn(|a| Lane::new(self.cols[a][s..s + LANES].try_into().expect("a lane")))
    }

    /// Packs the points of `grid`'s `cells` within `reach` (their attributes, in the grid's
    /// order), eight candidates at a time: one lane test and one permutation per column for
    /// each block ([`compress`]), with no branch on the candidates.
    pub fn pack_reach(&self, grid: &Grid, cells: &[u32], reach: &CellReach, pk: &mut Packed<K>) {
        pk.start(grid.count_points_in(cells) + LANES);
        let mut out = pk.flat_mut();
        let mut k = 0;
        for &c in cells {
            let range = grid.cell_range(c as usize);
            for s in range.clone().step_by(LANES) {
                let block = self.lanes_at(s);
                let tail = (range.end - s).min(LANES);
                let mask = reach.holds_lanes(block[0], block[1], block[2]) & ((1 << tail) - 1);
                k += compress(block, mask, out.each_mut().map(|o| &mut o[k..]));
            }
        }
        pk.finish(k);
    }
}

/// For each of the 256 masks of eight lanes, the lanes whose bit is set, in lane order.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
const COMPRESS: [[u32; LANES]; 256] = {
    let mut table = [[0; LANES]; 256];
    let mut mask = 0;
    while mask < 256 {
        let (mut lane, mut k) = (0, 0);
        while lane < LANES {
            if mask & (1 << lane) != 0 {
                table[mask][k] = lane as u32;
                k += 1;
            }
            lane += 1;
        }
        mask += 1;
    }
    table
};

/// Writes the lanes of each of `lanes` whose bit is set in `mask` (bit `l` for lane `l`) to
/// the front of the matching slice of `out`, in lane order, and returns how many. Every
/// output must hold at least [`LANES`] values; all of the first [`LANES`] may be overwritten.
/// One permutation a column where the target has AVX2, a branch-free loop where it does not.
#[inline(always)]
pub fn compress<const K: usize>(lanes: [Lane; K], mask: u32, out: [&mut [f32]; K]) -> usize {
    let mask = mask as usize & 0xff;
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        use std::arch::x86_64::*;
        let perm: __m256i = bytemuck::cast(COMPRESS[mask]);
        for (lane, out) in lanes.into_iter().zip(out) {
            // SAFETY: AVX2 is enabled at compile time (the `cfg` above); the permutation
            // only moves lanes between registers.
            let kept = unsafe { _mm256_permutevar8x32_ps(bytemuck::cast(lane), perm) };
            out[..LANES].copy_from_slice(&bytemuck::cast::<__m256, [f32; LANES]>(kept));
        }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    for (lane, out) in lanes.into_iter().zip(out) {
        let (lane, out) = (lane.as_array(), &mut out[..LANES]);
        let mut n = 0;
        for l in 0..LANES {
            out[n] = lane[l];
            n += (mask >> l) & 1;
        }
    }
    mask.count_ones() as usize
}

/// The sum of the lanes, in lane order.
#[inline(always)]
pub fn sum(acc: Lane) -> f32 {
    acc.as_array().iter().fold(0.0, |s, &a| s + a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compress_keeps_the_masked_lanes_in_order() {
        let a = Lane::new(std::array::from_fn(|l| l as f32));
        let b = Lane::new(std::array::from_fn(|l| 10.0 + l as f32));
        for mask in 0..256_u32 {
            let (mut out_a, mut out_b) = ([-1.0; LANES + 2], [-1.0; LANES + 2]);
            let n = compress([a, b], mask, [&mut out_a, &mut out_b]);
            let kept: Vec<f32> = (0..LANES)
                .filter(|l| mask & (1 << l) != 0)
                .map(|l| l as f32)
                .collect();
            assert_eq!(n, kept.len());
            assert_eq!(&out_a[..n], &kept[..]);
            assert!(out_b[..n].iter().zip(&kept).all(|(b, a)| *b == a + 10.0));
            assert_eq!(out_a[LANES..], [-1.0, -1.0]);
        }
    }

    #[test]
    fn lane_packing_keeps_the_same_candidates_as_the_reach_test() {
        let h = 0.1;
        let mut s = 7_u32;
        let mut next = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1 << 24) as f32
        };
        let points: Vec<Vector3<f32>> = (0..3000)
            .map(|_| Vector3::new(next(), next(), next()) * 0.6)
            .collect();
        let mut grid = Grid::new(h);
        grid.build(&points);
        let mut columns = GridColumns::<4>::default();
        columns.gather(&grid, |i| {
            let x = points[i];
            [x.x, x.y, x.z, f32::from_bits(i as u32)]
        });
        let mut pk = Packed::<4>::default();
        for c in 0..grid.cell_count() {
            let coord = grid.coord(c);
            let (cells, reach) = (grid.cells_around(coord), CellReach::new(coord, h));
            columns.pack_reach(&grid, &cells, &reach, &mut pk);
            let mut expected = Vec::new();
            grid.for_each_point_in(&cells, |j| {
                if reach.holds(&points[j]) {
                    expected.push(j as u32);
                }
            });
            let packed: Vec<u32> = pk
                .col(3)
                .iter()
                .flat_map(|l| *l.as_array())
                .map(f32::to_bits)
                .take(pk.len())
                .collect();
            assert_eq!(packed, expected, "cell {c}");
            let xs: Vec<f32> = pk.col(0).iter().flat_map(|l| *l.as_array()).collect();
            assert!(
                xs[..pk.len()]
                    .iter()
                    .zip(&expected)
                    .all(|(&x, &j)| x == points[j as usize].x)
            );
            assert!(xs[pk.len()..].iter().all(|&x| x == FAR));
        }
    }

    #[test]
    fn packing_pads_with_far_points_and_zeros() {
        let mut p = Packed::<4>::default();
        p.start(16);
        for k in 0..16 {
            p.set(k, [-1.0; 4]);
        }
        p.finish(16);
        p.start(12);
        for k in 0..10 {
            p.set(k, [k as f32, 0.0, 0.0, 1.0]);
        }
        p.finish(10);
        assert_eq!(p.len(), 10);
        assert_eq!(p.col(0).len(), 2);
        assert_eq!(p.col(0)[1].as_array()[1], 9.0);
        assert_eq!(p.col(0)[1].as_array()[2], FAR);
        // The sum of the weight column counts the real candidates only, though the last
        // lane held candidates of the earlier, larger block.
        let total: f32 = p.col(3).iter().map(|&l| sum(l)).sum();
        assert_eq!(total, 10.0);
    }
}
