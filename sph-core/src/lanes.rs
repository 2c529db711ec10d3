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

use crate::grid::CellCoord;
use nalgebra::Vector3;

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
    /// pads the rest of the last one.
    #[inline]
    pub fn finish(&mut self, len: usize) {
        let blocks = len.div_ceil(LANES);
        for (k, c) in self.cols.iter_mut().enumerate() {
            c.truncate(blocks);
            if let Some(last) = c.last_mut() {
                let pad = if k < 3 { FAR } else { 0.0 };
                last.as_mut_array()[len - (blocks - 1) * LANES..].fill(pad);
            }
        }
        self.len = len;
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

/// Writes the lanes of `a` and of `b` whose bit is set in `mask` (bit `l` for lane `l`) to
/// the front of `out_a` and `out_b`, in lane order, and returns how many. Both outputs must
/// hold at least [`LANES`] values; all of the first [`LANES`] may be overwritten. One
/// permutation a lane where the target has AVX2, a branch-free loop where it does not.
#[inline(always)]
pub fn compress2(a: Lane, b: Lane, mask: u32, out_a: &mut [f32], out_b: &mut [f32]) -> usize {
    let mask = mask as usize & 0xff;
    let (out_a, out_b) = (&mut out_a[..LANES], &mut out_b[..LANES]);
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        use std::arch::x86_64::*;
        let perm: __m256i = bytemuck::cast(COMPRESS[mask]);
        // SAFETY: AVX2 is enabled at compile time (the `cfg` above); the permutation only
        // moves lanes between registers.
        let (a, b) = unsafe {
            (
                _mm256_permutevar8x32_ps(bytemuck::cast(a), perm),
                _mm256_permutevar8x32_ps(bytemuck::cast(b), perm),
            )
        };
        out_a.copy_from_slice(&bytemuck::cast::<__m256, [f32; LANES]>(a));
        out_b.copy_from_slice(&bytemuck::cast::<__m256, [f32; LANES]>(b));
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        let (a, b) = (a.as_array(), b.as_array());
        let mut n = 0;
        for l in 0..LANES {
            out_a[n] = a[l];
            out_b[n] = b[l];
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
            let n = compress2(a, b, mask, &mut out_a, &mut out_b);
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
