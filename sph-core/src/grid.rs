//! Neighbour search by compact hashing (Ihmsen, Akinci, Becker, Teschner 2011, "A parallel
//! SPH implementation on multi-core CPUs").
//!
//! Space is cut into cubic cells of edge `h` (the support radius), so every neighbour of a
//! point lies in the 3 × 3 × 3 block of cells around it. Only non-empty cells are stored, in a
//! compact list sorted along a Z-order (Morton) curve; a hash table over the cell coordinates
//! maps a cell to its place in that list. Memory is proportional to the number of particles,
//! not to the volume of the domain, and the domain may be unbounded.
//!
//! Where the points' bounding box holds only a few cells per point (a fluid in its tank), a
//! dense table over the box replaces the hash table: one bit per cell of the box and a
//! running count every 64 cells rank the non-empty cells, so a look-up is at most three
//! loads and a population count, and the table costs 1.5 bits per cell of the box plus
//! 4 bytes per non-empty cell (a `u32` per cell of the box took 11 bytes per fluid particle
//! for the reference dam break's walls).
//!
//! Two choices differ from the paper, both documented here:
//! - the hash table uses open addressing with linear probing (the paper chains per bucket);
//!   collisions are resolved by comparing the full cell coordinates, so far-apart cells that
//!   hash alike are never confused;
//! - the sort key is the full 96-bit Morton code of the cell coordinates, made unique per
//!   cell by offsetting against the smallest coordinate, so particles of one cell are always
//!   contiguous whatever the extent of the set.

use nalgebra::Vector3;
use rayon::prelude::*;
use std::ops::Range;

const EMPTY: u32 = u32::MAX;

/// Integer coordinates of a grid cell.
pub type CellCoord = [i32; 3];

/// A compact-hashing grid over one point set.
///
/// Built from positions with [`Grid::build`]; the particle arrays themselves are not moved.
/// [`Grid::order`] lists the particle indices grouped by cell, cells in Z-order — unless the
/// points are in that order already (the solver re-sorts its fluid along it every step, and
/// a single static body is stored in it), in which case nothing per point is stored beyond
/// the sort scratch: cell `c` holds the points `cell_range(c)` themselves.
#[derive(Clone, Debug, Default)]
pub struct Grid {
    cell_size: f32,
    inv_cell_size: f32,
    /// `(sort key, particle index)` scratch, kept to avoid allocation in the step: 30-bit
    /// Morton keys while the points span fewer than 2¹⁰ cells on every axis (8 bytes a
    /// point), …
    small_keys: Vec<(u32, u32)>,
    /// … 63-bit ones below 2²¹ cells (16 bytes a point), …
    keys: Vec<(u64, u32)>,
    /// … 96-bit ones beyond (32 bytes a point).
    wide_keys: Vec<(u128, u32)>,
    /// Number of points.
    len: usize,
    /// Whether the points are in grid order, `order` and `cell_of` then being empty.
    in_order: bool,
    /// Particle indices, grouped by cell, cells in Z-order; empty while `in_order`.
    order: Vec<u32>,
    /// For each particle, the index of its cell in `cell_coords`; empty while `in_order`.
    cell_of: Vec<u32>,
    /// Coordinates of the non-empty cells, in Z-order.
    cell_coords: Vec<CellCoord>,
    /// `order[cell_starts[c]..cell_starts[c + 1]]` are the particles of cell `c`.
    cell_starts: Vec<u32>,
    /// Open-addressed hash table of cell indices; `EMPTY` marks a free slot. Empty while
    /// the dense table is in use.
    table: Vec<u32>,
    /// Where the points' bounding box holds few cells per point: one bit per cell of the
    /// box, x fastest, set for the non-empty cells. Empty while the hash table is in use.
    dense_bits: Vec<u64>,
    /// The number of bits set in `dense_bits` before each word.
    dense_rank: Vec<u32>,
    /// The cell indices of the set bits, in the order of the bits.
    dense_cells: Vec<u32>,
    /// Smallest cell coordinates and extent (in cells) of the points' bounding box, which
    /// the dense table covers when in use.
    box_min: CellCoord,
    box_extent: [u64; 3],
}

/// A bounding box of at most this many cells per point, plus a constant, gets a dense
/// look-up table: at most 6 bytes a point for the bits and their counts, plus 4 a cell. A dam
/// break spread over its tank has about 2.5 cells of the box per fluid particle; a thin
/// moving body in a wide box (scene 2's cylinders) has tens, and the hash table would cost
/// it 27 probes per fluid cell per pass.
const DENSE_CELLS_PER_POINT: u64 = 32;
const DENSE_CELLS_EXTRA: u64 = 1 << 16;

/// The smallest and largest cell coordinates of `positions` on each axis, for cells of edge
/// `1/inv_cell_size` (`([i32::MAX; 3], [i32::MIN; 3])` for no position).
pub fn cell_bounds(positions: &[Vector3<f32>], inv_cell_size: f32) -> (CellCoord, CellCoord) {
    positions
        .par_iter()
        .map(|x| {
            let c = cell_coord(x, inv_cell_size);
            (c, c)
        })
        .reduce(
            || ([i32::MAX; 3], [i32::MIN; 3]),
            |(a0, a1), (b0, b1)| {
                (
                    std::array::from_fn(|k| a0[k].min(b0[k])),
                    std::array::from_fn(|k| a1[k].max(b1[k])),
                )
            },
        )
}

/// Fills `keys` with `(key(x_i), i)` and sorts it. Keys are unique (they carry the index), so
/// the unstable sort is deterministic. After the solver's periodic re-sort the input is nearly
/// ordered, which this sort exploits.
fn fill_sorted<K: Ord + Copy + Default + Send + Sync>(
    keys: &mut Vec<(K, u32)>,
    positions: &[Vector3<f32>],
    key: impl Fn(&Vector3<f32>) -> K + Sync,
) {
    keys.resize(positions.len(), (K::default(), 0));
    keys.par_iter_mut()
        .zip(positions.par_iter())
        .enumerate()
        .for_each(|(i, (k, x))| *k = (key(x), i as u32));
    keys.par_sort_unstable();
}

/// The points of sorted `(key, index)` pairs in order, each with whether its key differs from
/// the one before (it starts a new cell).
fn cells_from_sorted<K: PartialEq + Copy>(
    keys: &[(K, u32)],
) -> impl Iterator<Item = (u32, bool)> + '_ {
    keys.iter()
        .enumerate()
        .map(|(k, &(key, i))| (i, k == 0 || keys[k - 1].0 != key))
}

/// The cell that holds `x` for cells of edge `1/inv_cell_size`.
#[inline]
pub fn cell_coord(x: &Vector3<f32>, inv_cell_size: f32) -> CellCoord {
    // `as` saturates for out-of-range values; such points share a cell and are separated by
    // the distance test.
    [
        (x.x * inv_cell_size).floor() as i32,
        (x.y * inv_cell_size).floor() as i32,
        (x.z * inv_cell_size).floor() as i32,
    ]
}

/// Spreads the low 21 bits of `v` so that two zero bits follow each bit.
#[inline]
fn spread3(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f00000000ffff;
    x = (x | (x << 16)) & 0x1f0000ff0000ff;
    x = (x | (x << 8)) & 0x100f00f00f00f00f;
    x = (x | (x << 4)) & 0x10c30c30c30c30c3;
    x = (x | (x << 2)) & 0x1249249249249249;
    x
}

/// Morton (Z-order) code of three unsigned 32-bit coordinates: all 96 bits interleaved, most
/// significant first, so that it is unique per cell.
#[inline]
pub fn morton96(x: u32, y: u32, z: u32) -> u128 {
    let lo = spread3(x as u64) | (spread3(y as u64) << 1) | (spread3(z as u64) << 2);
    let (hx, hy, hz) = ((x >> 21) as u64, (y >> 21) as u64, (z >> 21) as u64);
    let hi = spread3(hx) | (spread3(hy) << 1) | (spread3(hz) << 2);
    ((hi as u128) << 63) | lo as u128
}

/// The 3 × 3 × 3 block of cells around `c`, `c` included, in a fixed order (x fastest).
/// Offsets that would leave the `i32` range are dropped, so no cell is visited twice.
#[inline]
fn block_around(c: CellCoord) -> impl Iterator<Item = CellCoord> {
    (-1..=1).flat_map(move |dz| {
        (-1..=1).flat_map(move |dy| {
            (-1..=1).filter_map(move |dx| {
                Some([
                    c[0].checked_add(dx)?,
                    c[1].checked_add(dy)?,
                    c[2].checked_add(dz)?,
                ])
            })
        })
    })
}

/// Hash of a cell (Teschner et al. 2003, large primes xor-ed), reduced by `mask`.
#[inline]
fn hash(c: &CellCoord, mask: usize) -> usize {
    let h = (c[0] as u32).wrapping_mul(73_856_093)
        ^ (c[1] as u32).wrapping_mul(19_349_663)
        ^ (c[2] as u32).wrapping_mul(83_492_791);
    h as usize & mask
}

impl Grid {
    /// An empty grid with cells of edge `cell_size` (the support radius).
    pub fn new(cell_size: f32) -> Self {
        Self {
            cell_size,
            inv_cell_size: 1.0 / cell_size,
            ..Self::default()
        }
    }

    /// The cell edge length.
    pub fn cell_size(&self) -> f32 {
        self.cell_size
    }

    /// Rebuilds the grid over `positions`. All positions must be finite, and there must be
    /// fewer than 2³¹ of them.
    pub fn build(&mut self, positions: &[Vector3<f32>]) {
        self.build_cells(positions);
        let perm = self.permutation();
        let in_order = (0..perm.len()).all(|k| perm.source(k) == k);
        self.in_order = in_order;
        if in_order {
            self.order = Vec::new();
            self.cell_of = Vec::new();
            return;
        }
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        let perm = self.permutation();
        order.extend((0..perm.len()).map(|k| perm.source(k) as u32));
        let mut cell_of = std::mem::take(&mut self.cell_of);
        cell_of.resize(order.len(), 0);
        for c in 0..self.cell_count() {
            for &i in &order[self.cell_range(c)] {
                cell_of[i as usize] = c as u32;
            }
        }
        self.order = order;
        self.cell_of = cell_of;
    }

    /// Builds the grid over `positions` as they will be once re-ordered by the returned
    /// permutation (the Z-order sort): the caller must move every point `source(k)` to `k`.
    /// The grid then holds nothing per point but the sort scratch the permutation lives in.
    pub(crate) fn build_sorted(&mut self, positions: &[Vector3<f32>]) -> Permutation<'_> {
        self.build_cells(positions);
        self.in_order = true;
        self.order = Vec::new();
        self.cell_of = Vec::new();
        self.permutation()
    }

    /// The sort scratch as the permutation that sorts the points.
    fn permutation(&mut self) -> Permutation<'_> {
        if !self.small_keys.is_empty() {
            Permutation::Small(&mut self.small_keys)
        } else if !self.keys.is_empty() {
            Permutation::Narrow(&mut self.keys)
        } else {
            Permutation::Wide(&mut self.wide_keys)
        }
    }

    /// Sorts the points and groups them into cells: the cell lists and the look-up table.
    fn build_cells(&mut self, positions: &[Vector3<f32>]) {
        let n = positions.len();
        assert!(n < 1 << 31, "a grid holds fewer than 2³¹ points");
        self.len = n;
        let inv = self.inv_cell_size;
        let (coords_min, coords_max) = cell_bounds(positions, inv);
        let spans_under = |bits: u32| {
            (0..3).all(|a| n == 0 || (coords_max[a] as i64 - coords_min[a] as i64) < (1 << bits))
        };
        let offsets = |x: &Vector3<f32>| {
            let c = cell_coord(x, inv);
            std::array::from_fn::<u32, 3, _>(|a| c[a].wrapping_sub(coords_min[a]) as u32)
        };
        let morton = |x: &Vector3<f32>| {
            let o = offsets(x);
            morton96(o[0], o[1], o[2])
        };
        // The same Morton code in the narrowest integer that holds it: the order is the same
        // whichever is used. Only the width in use keeps its scratch.
        let small = std::mem::take(&mut self.small_keys);
        let narrow = std::mem::take(&mut self.keys);
        let wide = std::mem::take(&mut self.wide_keys);
        if spans_under(10) {
            self.small_keys = self.sort_into_cells(small, positions, |x| morton(x) as u32);
        } else if spans_under(21) {
            self.keys = self.sort_into_cells(narrow, positions, |x| morton(x) as u64);
        } else {
            self.wide_keys = self.sort_into_cells(wide, positions, morton);
        }
        self.cell_starts.push(n as u32);

        let extent: [u64; 3] = std::array::from_fn(|a| {
            (coords_max[a] as i64 - coords_min[a] as i64 + 1).max(0) as u64
        });
        let box_cells = extent[0]
            .saturating_mul(extent[1])
            .saturating_mul(extent[2]);
        self.box_min = coords_min;
        self.box_extent = extent;
        if n > 0 && box_cells <= DENSE_CELLS_PER_POINT * n as u64 + DENSE_CELLS_EXTRA {
            self.table.clear();
            self.build_dense(box_cells as usize);
            return;
        }
        self.dense_bits.clear();
        self.dense_rank.clear();
        self.dense_cells.clear();
        let size = (2 * self.cell_coords.len()).next_power_of_two().max(16);
        self.table.clear();
        self.table.resize(size, EMPTY);
        let mask = size - 1;
        for (c, coord) in self.cell_coords.iter().enumerate() {
            let mut slot = hash(coord, mask);
            while self.table[slot] != EMPTY {
                slot = (slot + 1) & mask;
            }
            self.table[slot] = c as u32;
        }
    }

    /// Fills the dense table over the points' box of `box_cells` cells.
    fn build_dense(&mut self, box_cells: usize) {
        let mut bits = std::mem::take(&mut self.dense_bits);
        bits.clear();
        bits.resize(box_cells.div_ceil(64), 0);
        for coord in &self.cell_coords {
            let slot = self.dense_slot(coord).expect("a cell of the box");
            bits[slot / 64] |= 1 << (slot % 64);
        }
        self.dense_rank.clear();
        let mut count = 0;
        for w in &bits {
            self.dense_rank.push(count);
            count += w.count_ones();
        }
        self.dense_bits = bits;
        self.dense_cells.clear();
        self.dense_cells.resize(self.cell_coords.len(), EMPTY);
        for (c, coord) in self.cell_coords.iter().enumerate() {
            let slot = self.dense_slot(coord).expect("a cell of the box");
            let rank = self.dense_rank_of(slot).expect("a non-empty cell");
            self.dense_cells[rank] = c as u32;
        }
    }

    /// The rank of box cell `slot` among the non-empty ones, if it is non-empty.
    #[inline]
    fn dense_rank_of(&self, slot: usize) -> Option<usize> {
        let word = self.dense_bits[slot / 64];
        let bit = slot % 64;
        if (word >> bit) & 1 == 0 {
            return None;
        }
        let below = (word & ((1 << bit) - 1)).count_ones();
        Some(self.dense_rank[slot / 64] as usize + below as usize)
    }

    /// The cell index at box cell `slot` of the dense table, if it is non-empty.
    #[inline]
    fn dense_cell(&self, slot: usize) -> Option<u32> {
        self.dense_rank_of(slot).map(|r| self.dense_cells[r])
    }

    /// The place of `coord` in the dense table, if it lies in its box.
    #[inline]
    fn dense_slot(&self, coord: &CellCoord) -> Option<usize> {
        let mut slot = 0_usize;
        for a in (0..3).rev() {
            let o = (coord[a] as i64 - self.box_min[a] as i64) as u64;
            if o >= self.box_extent[a] {
                return None;
            }
            slot = slot * self.box_extent[a] as usize + o as usize;
        }
        Some(slot)
    }

    /// Frees the sort scratch kept for the next [`Grid::build`], and the spare capacity of
    /// the cell lists: for a grid that is built once (static boundaries) they are 8–32 bytes
    /// per point and up to half the cell lists, held for nothing.
    pub fn release_scratch(&mut self) {
        self.small_keys = Vec::new();
        self.keys = Vec::new();
        self.wide_keys = Vec::new();
        self.cell_coords.shrink_to_fit();
        self.cell_starts.shrink_to_fit();
    }

    /// Sorts the points by `key` in the scratch `keys` and groups them into cells; returns the
    /// scratch for the next build.
    fn sort_into_cells<K: Ord + Copy + Default + Send + Sync>(
        &mut self,
        mut keys: Vec<(K, u32)>,
        positions: &[Vector3<f32>],
        key: impl Fn(&Vector3<f32>) -> K + Sync,
    ) -> Vec<(K, u32)> {
        fill_sorted(&mut keys, positions, key);
        self.group_cells(positions, cells_from_sorted(&keys));
        keys
    }

    /// Groups the sorted points into cells (`cell_coords`, `cell_starts`); `sorted` yields
    /// each point's index and whether it starts a new cell.
    fn group_cells(
        &mut self,
        positions: &[Vector3<f32>],
        sorted: impl Iterator<Item = (u32, bool)>,
    ) {
        let inv = self.inv_cell_size;
        self.cell_coords.clear();
        self.cell_starts.clear();
        for (k, (i, new_cell)) in sorted.enumerate() {
            if new_cell {
                self.cell_starts.push(k as u32);
                self.cell_coords
                    .push(cell_coord(&positions[i as usize], inv));
            }
        }
    }

    /// Number of points the grid was built over.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the grid holds no point.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Number of non-empty cells.
    pub fn cell_count(&self) -> usize {
        self.cell_coords.len()
    }

    /// Particle indices grouped by cell, cells in Z-order; `None` when the points are in that
    /// order already (the `k`-th is point `k`). Re-ordering particle arrays by this
    /// permutation is the solver's Z-order sort.
    pub fn order(&self) -> Option<&[u32]> {
        (!self.in_order).then_some(&self.order[..])
    }

    /// The particles of cell `c`, in grid order.
    #[inline]
    pub fn points_in(&self, c: usize) -> CellPoints<'_> {
        let range = self.cell_range(c);
        if self.in_order {
            CellPoints::InOrder(range)
        } else {
            CellPoints::Listed(self.order[range].iter())
        }
    }

    /// Number of particles in the cells `cells`.
    #[inline]
    pub fn count_points_in(&self, cells: &[u32]) -> usize {
        cells
            .iter()
            .map(|&c| self.cell_range(c as usize).len())
            .sum()
    }

    /// Calls `f(j)` for every particle `j` of the cells `cells`, in grid order.
    #[inline(always)]
    pub fn for_each_point_in(&self, cells: &[u32], mut f: impl FnMut(usize)) {
        // One call site of `f`, so that the caller's body is inlined into the loop.
        let order = (!self.in_order).then_some(&self.order[..]);
        for &c in cells {
            for k in self.cell_range(c as usize) {
                f(order.map_or(k, |o| o[k] as usize));
            }
        }
    }

    /// The index of the cell that holds particle `i` (a binary search over the cells when the
    /// points are in grid order; [`Grid::walk_cells`] is O(1) per point).
    #[inline]
    pub fn cell_of(&self, i: usize) -> usize {
        if self.in_order {
            self.cell_starts.partition_point(|&s| s as usize <= i) - 1
        } else {
            self.cell_of[i] as usize
        }
    }

    /// The cells of points asked for in increasing index order, in O(1) per point.
    pub fn walk_cells(&self) -> CellWalk<'_> {
        CellWalk {
            grid: self,
            cell: 0,
        }
    }

    /// The coordinates of cell `c`.
    #[inline]
    pub fn coord(&self, c: usize) -> CellCoord {
        self.cell_coords[c]
    }

    /// The range of [`Grid::order`] that holds the particles of cell `c`.
    #[inline]
    pub fn cell_range(&self, c: usize) -> Range<usize> {
        self.cell_starts[c] as usize..self.cell_starts[c + 1] as usize
    }

    /// The index of the non-empty cell with coordinates `coord`, if any.
    #[inline]
    pub fn find(&self, coord: &CellCoord) -> Option<usize> {
        if !self.dense_bits.is_empty() {
            return self.dense_cell(self.dense_slot(coord)?).map(|c| c as usize);
        }
        if self.table.is_empty() {
            return None;
        }
        let mask = self.table.len() - 1;
        let mut slot = hash(coord, mask);
        loop {
            let c = self.table[slot];
            if c == EMPTY {
                return None;
            }
            if self.cell_coords[c as usize] == *coord {
                return Some(c as usize);
            }
            slot = (slot + 1) & mask;
        }
    }

    /// Calls `f(j, x_j)` for every point `j` of `positions` (the set the grid was built over)
    /// with `|x − x_j| < radius`. Visits cells in a fixed order, so the call sequence is
    /// deterministic.
    ///
    /// # Panics
    /// If `radius` exceeds the cell size: the 27 cells around `x` would not hold every point
    /// within it.
    #[inline(always)]
    pub fn for_each_neighbor(
        &self,
        x: &Vector3<f32>,
        radius: f32,
        positions: &[Vector3<f32>],
        mut f: impl FnMut(usize, &Vector3<f32>),
    ) {
        assert!(
            radius <= self.cell_size * (1.0 + 1e-6),
            "radius {radius} exceeds the cell size {}",
            self.cell_size
        );
        let r2 = radius * radius;
        let cells = self.cells_around(cell_coord(x, self.inv_cell_size));
        self.for_each_point_in(&cells, |j| {
            let xj = &positions[j];
            if (x - xj).norm_squared() < r2 {
                f(j, xj);
            }
        });
    }

    /// The non-empty cells of this grid among the 3 × 3 × 3 block around the cell `coord`
    /// (itself included), in a fixed order: x fastest, then y, then z. Computed where it is
    /// needed, once per cell a pass packs, instead of stored per cell: 27 slots a cell for
    /// each pair of grids would cost about 30 bytes per fluid particle. With the dense table
    /// and the block inside its box, it is 27 loads at fixed offsets.
    #[inline]
    pub fn cells_around(&self, coord: CellCoord) -> CellBlock {
        let mut out = CellBlock {
            cells: [0; 27],
            len: 0,
        };
        if self.is_empty() {
            return out;
        }
        // The block's lowest corner relative to the points' box.
        let lo: [i64; 3] = std::array::from_fn(|a| coord[a] as i64 - 1 - self.box_min[a] as i64);
        let extent = self.box_extent.map(|e| e as i64);
        if (0..3).any(|a| lo[a] + 2 < 0 || lo[a] >= extent[a]) {
            // No cell of the block holds a point.
            return out;
        }
        let mut k = 0;
        if !self.dense_bits.is_empty() && (0..3).all(|a| lo[a] >= 0 && lo[a] + 2 < extent[a]) {
            let (ex, exy) = (extent[0] as usize, (extent[0] * extent[1]) as usize);
            let base = lo[0] as usize + lo[1] as usize * ex + lo[2] as usize * exy;
            for dz in 0..3 {
                for dy in 0..3 {
                    let row = base + dy * ex + dz * exy;
                    for slot in row..row + 3 {
                        if let Some(c) = self.dense_cell(slot) {
                            out.cells[k] = c;
                            k += 1;
                        }
                    }
                }
            }
        } else {
            for nc in block_around(coord) {
                if let Some(c) = self.find(&nc) {
                    out.cells[k] = c as u32;
                    k += 1;
                }
            }
        }
        out.len = k as u8;
        out
    }
}

/// The particles of one cell, from [`Grid::points_in`].
#[derive(Clone, Debug)]
pub enum CellPoints<'a> {
    /// The points are in grid order: the cell holds these indices.
    InOrder(Range<usize>),
    /// The cell's entries of [`Grid::order`].
    Listed(std::slice::Iter<'a, u32>),
}

impl Iterator for CellPoints<'_> {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        match self {
            CellPoints::InOrder(r) => r.next(),
            CellPoints::Listed(it) => it.next().map(|&j| j as usize),
        }
    }
}

/// The cell of each point of a grid, asked for in increasing index order ([`Grid::walk_cells`]).
pub struct CellWalk<'a> {
    grid: &'a Grid,
    cell: usize,
}

impl CellWalk<'_> {
    /// The cell that holds point `i`; O(1) when `i` is in the last cell asked for or the next.
    #[inline]
    pub fn cell_of(&mut self, i: usize) -> usize {
        let g = self.grid;
        if !g.in_order {
            return g.cell_of[i] as usize;
        }
        let starts = &g.cell_starts;
        let inside = |c: usize| starts[c] as usize <= i && i < starts[c + 1] as usize;
        if !(self.cell < g.cell_count() && inside(self.cell)) {
            self.cell = if self.cell + 1 < g.cell_count() && inside(self.cell + 1) {
                self.cell + 1
            } else {
                g.cell_of(i)
            };
        }
        self.cell
    }
}

/// The permutation that sorts a grid's points, living in its sort scratch: point
/// `source(k)` goes to place `k`. Each place can be marked once (the top bit of its index),
/// for an in-place re-order along the cycles.
pub(crate) enum Permutation<'a> {
    Small(&'a mut [(u32, u32)]),
    Narrow(&'a mut [(u64, u32)]),
    Wide(&'a mut [(u128, u32)]),
}

const MARK: u32 = 1 << 31;

impl Permutation<'_> {
    #[inline]
    fn entry(&self, k: usize) -> u32 {
        match self {
            Permutation::Small(p) => p[k].1,
            Permutation::Narrow(p) => p[k].1,
            Permutation::Wide(p) => p[k].1,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        match self {
            Permutation::Small(p) => p.len(),
            Permutation::Narrow(p) => p.len(),
            Permutation::Wide(p) => p.len(),
        }
    }

    /// The point that goes to place `k`.
    #[inline]
    pub fn source(&self, k: usize) -> usize {
        (self.entry(k) & !MARK) as usize
    }

    /// Whether place `k` is marked.
    #[inline]
    pub fn is_marked(&self, k: usize) -> bool {
        self.entry(k) & MARK != 0
    }

    /// Marks place `k`.
    #[inline]
    pub fn mark(&mut self, k: usize) {
        match self {
            Permutation::Small(p) => p[k].1 |= MARK,
            Permutation::Narrow(p) => p[k].1 |= MARK,
            Permutation::Wide(p) => p[k].1 |= MARK,
        }
    }
}

/// The non-empty cells of one grid around a cell, from [`Grid::cells_around`]; dereferences
/// to their indices.
#[derive(Clone, Copy, Debug, Default)]
pub struct CellBlock {
    cells: [u32; 27],
    len: u8,
}

impl std::ops::Deref for CellBlock {
    type Target = [u32];

    #[inline]
    fn deref(&self) -> &[u32] {
        &self.cells[..self.len as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_force(points: &[Vector3<f32>], x: &Vector3<f32>, radius: f32) -> Vec<usize> {
        let mut v: Vec<usize> = (0..points.len())
            .filter(|&j| (x - points[j]).norm_squared() < radius * radius)
            .collect();
        v.sort();
        v
    }

    fn grid_query(grid: &Grid, points: &[Vector3<f32>], x: &Vector3<f32>, r: f32) -> Vec<usize> {
        let mut v = Vec::new();
        grid.for_each_neighbor(x, r, points, |j, _| v.push(j));
        v.sort();
        v
    }

    /// The cell-block path the solver uses, around the cell of `x`.
    fn block_query(grid: &Grid, points: &[Vector3<f32>], x: &Vector3<f32>, r: f32) -> Vec<usize> {
        let mut v = Vec::new();
        grid.for_each_point_in(&grid.cells_around(cell_coord(x, grid.inv_cell_size)), |j| {
            if (x - points[j]).norm_squared() < r * r {
                v.push(j);
            }
        });
        v.sort();
        v
    }

    fn check(points: &[Vector3<f32>], h: f32) {
        let mut grid = Grid::new(h);
        grid.build(points);
        assert_eq!(grid.len(), points.len());
        let mut seen = listed(&grid);
        seen.sort();
        assert!(seen.iter().enumerate().all(|(k, &j)| k == j as usize));
        for (i, x) in points.iter().enumerate() {
            let expected = brute_force(points, x, h);
            assert_eq!(
                grid_query(&grid, points, x, h),
                expected,
                "point {i} at {x:?}"
            );
            assert_eq!(block_query(&grid, points, x, h), expected, "point {i}");
            assert_eq!(grid.cell_of(i), grid.find(&cell_coord(x, 1.0 / h)).unwrap());
            assert!(grid.points_in(grid.cell_of(i)).any(|j| j == i));
        }
        // Queries from points that are not in the set.
        for x in points
            .iter()
            .map(|p| p + Vector3::new(0.3 * h, -0.7 * h, 0.1 * h))
        {
            let expected = brute_force(points, &x, h);
            assert_eq!(grid_query(&grid, points, &x, h), expected);
            assert_eq!(block_query(&grid, points, &x, h), expected);
        }
        // The fixed-offset path over the dense table gives the cells in the same order as
        // looking each one up (the order the sums are taken in).
        for c in 0..grid.cell_count() {
            let coord = grid.coord(c);
            let looked_up: Vec<u32> = block_around(coord)
                .filter_map(|nc| grid.find(&nc))
                .map(|c| c as u32)
                .collect();
            assert_eq!(&*grid.cells_around(coord), &looked_up[..]);
        }
        // Cells far outside the points' box see nothing.
        for c in [[i32::MIN; 3], [i32::MAX; 3], [i32::MAX, 0, i32::MIN]] {
            assert!(grid.cells_around(c).is_empty());
        }
    }

    fn vec3(range: std::ops::Range<f32>) -> impl Strategy<Value = Vector3<f32>> {
        (range.clone(), range.clone(), range).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    proptest! {
        #[test]
        fn random_sets_match_brute_force(points in prop::collection::vec(vec3(-1.0..1.0), 0..400)) {
            check(&points, 0.15);
        }

        /// Points snapped to multiples of `h`: exactly on cell faces, edges and corners.
        #[test]
        fn points_on_cell_faces(cells in prop::collection::vec((-6i32..6, -6i32..6, -6i32..6, 0u8..3), 1..300)) {
            let h = 0.25_f32;
            let points: Vec<_> = cells
                .iter()
                .map(|&(x, y, z, frac)| {
                    let f = [0.0, 0.5, 1.0][frac as usize];
                    Vector3::new(x as f32 * h, y as f32 * h + f * h, z as f32 * h)
                })
                .collect();
            check(&points, h);
        }

        /// Clusters far apart, whose cells collide in a small hash table.
        #[test]
        fn far_apart_clusters(points in prop::collection::vec(vec3(-0.3..0.3), 1..60),
                              offsets in prop::collection::vec(vec3(-1.0e5..1.0e5), 1..6)) {
            let mut all = Vec::new();
            for o in &offsets {
                all.extend(points.iter().map(|p| p + o));
            }
            check(&all, 0.1);
        }
    }

    /// Every point in grid order, through the public cell lists.
    fn listed(grid: &Grid) -> Vec<u32> {
        (0..grid.cell_count())
            .flat_map(|c| grid.points_in(c))
            .map(|j| j as u32)
            .collect()
    }

    #[test]
    fn sorted_build_equals_a_rebuild_over_the_sorted_points() {
        let points: Vec<_> = (0..500)
            .map(|k| {
                let f = k as f32;
                Vector3::new((f * 0.37).sin(), (f * 0.11).cos(), (f * 0.71).sin() * 0.5)
            })
            .collect();
        let mut listing = Grid::new(0.2);
        listing.build(&points);
        let order = listing
            .order()
            .expect("the points are not in grid order")
            .to_vec();
        assert_eq!(order, listed(&listing));
        let mut grid = Grid::new(0.2);
        let perm = grid.build_sorted(&points);
        assert!((0..perm.len()).all(|k| perm.source(k) == order[k] as usize));
        let sorted: Vec<_> = order.iter().map(|&j| points[j as usize]).collect();
        let mut fresh = Grid::new(0.2);
        fresh.build(&sorted);
        // Points in grid order store no per-point lists.
        assert_eq!((grid.order(), fresh.order()), (None, None));
        assert!(fresh.cell_of.is_empty() && fresh.order.is_empty());
        for (i, x) in sorted.iter().enumerate() {
            assert_eq!(fresh.cell_of(i), fresh.find(&cell_coord(x, 5.0)).unwrap());
            assert_eq!(fresh.walk_cells().cell_of(i), fresh.cell_of(i));
        }
        let mut walk = fresh.walk_cells();
        assert!((0..sorted.len()).all(|i| walk.cell_of(i) == fresh.cell_of(i)));
        assert_eq!(grid.cell_coords, fresh.cell_coords);
        assert_eq!(grid.cell_starts, fresh.cell_starts);
        assert_eq!(grid.table, fresh.table);
        assert_eq!(
            (&grid.dense_bits, &grid.dense_rank, &grid.dense_cells),
            (&fresh.dense_bits, &fresh.dense_rank, &fresh.dense_cells)
        );
    }

    #[test]
    fn empty_and_single() {
        check(&[], 0.1);
        check(&[Vector3::new(-3.2, 0.0, 7.5)], 0.1);
        let mut g = Grid::new(0.1);
        g.build(&[]);
        assert!(g.is_empty());
        assert_eq!(g.find(&[0, 0, 0]), None);
    }

    #[test]
    fn colliding_hashes_are_kept_apart() {
        // Find two distinct cells with the same hash in a 16-slot table (the smallest).
        let base = [0, 0, 0];
        // Far enough that the two cells' box is too large for the dense table.
        let other = (100..100_000)
            .map(|k| [k * 7, -k * 3, k * 11])
            .find(|c| hash(c, 15) == hash(&base, 15))
            .expect("a colliding cell");
        let h = 1.0;
        let points = vec![
            Vector3::new(0.5, 0.5, 0.5),
            Vector3::new(
                other[0] as f32 + 0.5,
                other[1] as f32 + 0.5,
                other[2] as f32 + 0.5,
            ),
        ];
        let mut grid = Grid::new(h);
        grid.build(&points);
        assert!(grid.dense_bits.is_empty() && grid.table.len() == 16);
        check(&points, h);
    }

    #[test]
    fn negative_coordinates_and_z_order() {
        let points: Vec<_> = (0..64)
            .map(|k| Vector3::new(-(k % 4) as f32, -((k / 4) % 4) as f32, -(k / 16) as f32))
            .collect();
        check(&points, 1.0);
        // Z-order: the first 8 points of the order are one 2×2×2 block of cells.
        let mut g = Grid::new(1.0);
        g.build(&points);
        let first: Vec<_> = listed(&g)[..8]
            .iter()
            .map(|&j| points[j as usize])
            .collect();
        let span = |a: usize| {
            let v: Vec<f32> = first.iter().map(|p| p[a]).collect();
            v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
        };
        assert_eq!((span(0), span(1), span(2)), (1.0, 1.0, 1.0));
    }

    /// Whatever integer holds the keys (30-, 63- or 96-bit, chosen by the points' span), the
    /// order is the one of the full Morton code.
    #[test]
    fn every_key_width_gives_the_morton_order() {
        for span in [500.0_f32, 5.0e3, 5.0e6] {
            let points: Vec<_> = (0..300)
                .map(|k| {
                    let f = k as f32;
                    Vector3::new(
                        (f * 0.37).sin() * span,
                        (f * 0.11).cos() * 3.0,
                        (f * 0.71).sin() * span,
                    )
                })
                .collect();
            let mut grid = Grid::new(1.0);
            grid.build(&points);
            let (lo, _) = cell_bounds(&points, 1.0);
            let code = |j: u32| {
                let c = cell_coord(&points[j as usize], 1.0);
                let o: [u32; 3] = std::array::from_fn(|a| c[a].wrapping_sub(lo[a]) as u32);
                (morton96(o[0], o[1], o[2]), j)
            };
            let mut expected: Vec<u32> = (0..points.len() as u32).collect();
            expected.sort_by_key(|&j| code(j));
            assert_eq!(listed(&grid), expected, "span {span}");
            check(&points, 1.0);
        }
    }

    #[test]
    fn morton_interleaves_all_bits() {
        assert_eq!(morton96(1, 0, 0), 1);
        assert_eq!(morton96(0, 1, 0), 2);
        assert_eq!(morton96(0, 0, 1), 4);
        assert_eq!(morton96(2, 0, 0), 8);
        assert_eq!(morton96(1 << 21, 0, 0), 1 << 63);
        assert_eq!(morton96(0, 0, 1 << 31), 1 << 95);
    }
}
