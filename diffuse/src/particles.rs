//! Diffuse particle storage: structure-of-arrays, deletion by one linear compaction.

use sph_core::nalgebra::Vector3;

/// Spray, foam or bubble (scheme.md §3), by the fluid neighbours within `h`, the fluid the
/// walls mirror included ([`crate::FluidState::walls`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum Kind {
    /// Fewer than 6 fluid neighbours: ballistic.
    Spray = 0,
    /// 6 to 20 fluid neighbours: carried on the surface.
    Foam = 1,
    /// More than 20: inside the fluid, buoyant.
    Bubble = 2,
}

/// What became of a particle in the last advection.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Fate {
    /// Still live.
    Alive,
    /// Its lifetime ran out.
    Expired,
    /// It left the domain.
    LeftDomain,
    /// It hit a body.
    HitBoundary,
}

/// Live diffuse particles, column by column. 29 bytes each, plus one for the fate during a
/// step: 10⁶ particles take 30 MB.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct DiffuseParticles {
    positions: Vec<Vector3<f32>>,
    velocities: Vec<Vector3<f32>>,
    lifetimes: Vec<f32>,
    kinds: Vec<Kind>,
    fates: Vec<Fate>,
}

/// How many particles each cause removed in a compaction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Removed {
    /// Lifetime ran out.
    pub expired: u64,
    /// Left the domain.
    pub left_domain: u64,
    /// Hit a body, or were placed inside one at emission.
    pub hit_boundary: u64,
}

impl DiffuseParticles {
    /// Whether every column has one entry per particle.
    pub(crate) fn is_consistent(&self) -> bool {
        let n = self.positions.len();
        self.velocities.len() == n
            && self.lifetimes.len() == n
            && self.kinds.len() == n
            && self.fates.len() == n
    }

    /// Number of live particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Positions (m).
    pub fn positions(&self) -> &[Vector3<f32>] {
        &self.positions
    }

    /// Velocities (m/s).
    pub fn velocities(&self) -> &[Vector3<f32>] {
        &self.velocities
    }

    /// Remaining lifetimes (s).
    pub fn lifetimes(&self) -> &[f32] {
        &self.lifetimes
    }

    /// Kinds, as classified in the last step.
    pub fn kinds(&self) -> &[Kind] {
        &self.kinds
    }

    /// Adds a particle (its kind is set by the next classification).
    pub fn push(
        &mut self,
        position: Vector3<f32>,
        velocity: Vector3<f32>,
        lifetime: f32,
        kind: Kind,
    ) {
        self.positions.push(position);
        self.velocities.push(velocity);
        self.lifetimes.push(lifetime);
        self.kinds.push(kind);
        self.fates.push(Fate::Alive);
    }

    #[allow(clippy::type_complexity)]
    pub(crate) fn columns_mut(
        &mut self,
    ) -> (
        &mut [Vector3<f32>],
        &mut [Vector3<f32>],
        &mut [f32],
        &mut [Kind],
        &mut [Fate],
    ) {
        (
            &mut self.positions,
            &mut self.velocities,
            &mut self.lifetimes,
            &mut self.kinds,
            &mut self.fates,
        )
    }

    /// Removes every particle whose fate is not `Alive`, keeping the order of the rest, in
    /// one pass.
    pub(crate) fn compact(&mut self) -> Removed {
        let mut removed = Removed::default();
        let mut w = 0;
        for r in 0..self.len() {
            match self.fates[r] {
                Fate::Alive => {
                    if w != r {
                        self.positions[w] = self.positions[r];
                        self.velocities[w] = self.velocities[r];
                        self.lifetimes[w] = self.lifetimes[r];
                        self.kinds[w] = self.kinds[r];
                        self.fates[w] = Fate::Alive;
                    }
                    w += 1;
                }
                Fate::Expired => removed.expired += 1,
                Fate::LeftDomain => removed.left_domain += 1,
                Fate::HitBoundary => removed.hit_boundary += 1,
            }
        }
        self.positions.truncate(w);
        self.velocities.truncate(w);
        self.lifetimes.truncate(w);
        self.kinds.truncate(w);
        self.fates.truncate(w);
        removed
    }

    /// Re-orders the particles along the Z-order curve of cells of edge `h`, so that particles
    /// close in space are close in memory and their fluid neighbours are read from cache
    /// (it took a sixth off the advection of 59,000 particles, sort included). Each key holds
    /// the cell's Morton code above the particle's index; an LSD radix sort, 11 bits a pass,
    /// orders them by code and, being stable, by index among equal codes, so the order is the
    /// same for any thread count. `keys` and `spare` are kept by the caller; the columns are
    /// permuted one at a time, so 10⁶ particles peak below 64 MB. Skipped if the particles'
    /// cells need more than 32 bits of code (2¹⁰ cells or more on an axis). The system sorts
    /// every step: sorting every second or fourth step, even with the advection keeping the
    /// packs of its last four cells, cost the advection what it saved here (README).
    pub(crate) fn sort_by_cell(&mut self, h: f32, keys: &mut Vec<u64>, spare: &mut Vec<u64>) {
        use rayon::prelude::*;
        use sph_core::grid::{cell_bounds, cell_coord, morton96};
        const DIGIT: u32 = 11;
        let inv = 1.0 / h;
        let (min, max) = cell_bounds(&self.positions, inv);
        let extent = (0..3)
            .map(|a| (max[a] as i64 - min[a] as i64).max(0) as u64)
            .max()
            .unwrap_or(0);
        let code_bits = 3 * (u64::BITS - extent.leading_zeros());
        if self.len() > u32::MAX as usize || code_bits > 32 {
            return;
        }
        keys.clear();
        keys.par_extend(self.positions.par_iter().enumerate().map(|(i, x)| {
            let c = cell_coord(x, inv);
            let off = |a: usize| (c[a] - min[a]) as u32;
            ((morton96(off(0), off(1), off(2)) as u64) << 32) | i as u64
        }));
        spare.resize(keys.len(), 0);
        let mut shift = 32;
        while shift < 32 + code_bits {
            let digit = |k: u64| ((k >> shift) & ((1 << DIGIT) - 1)) as usize;
            let mut start = [0u32; 1 << DIGIT];
            for &k in keys.iter() {
                start[digit(k)] += 1;
            }
            let mut at = 0;
            for s in &mut start {
                (*s, at) = (at, at + *s);
            }
            for &k in keys.iter() {
                let d = digit(k);
                spare[start[d] as usize] = k;
                start[d] += 1;
            }
            std::mem::swap(keys, spare);
            shift += DIGIT;
        }
        fn permute<T: Copy + Send + Sync>(v: &mut Vec<T>, keys: &[u64]) {
            let sorted: Vec<T> = keys.par_iter().map(|&k| v[k as u32 as usize]).collect();
            *v = sorted;
        }
        permute(&mut self.positions, keys);
        permute(&mut self.velocities, keys);
        permute(&mut self.lifetimes, keys);
        permute(&mut self.kinds, keys);
        permute(&mut self.fates, keys);
    }

    /// Bytes held by the columns (capacity, not length).
    pub fn heap_bytes(&self) -> usize {
        self.positions.capacity() * 12
            + self.velocities.capacity() * 12
            + self.lifetimes.capacity() * 4
            + self.kinds.capacity()
            + self.fates.capacity()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic scatter of points in `[0, side)³`.
    fn scattered(n: usize, side: f32) -> DiffuseParticles {
        let mut p = DiffuseParticles::default();
        let mut s = 12345_u32;
        let mut next = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1 << 24) as f32 * side
        };
        for i in 0..n {
            let x = Vector3::new(next(), next(), next());
            p.push(x, Vector3::new(i as f32, 0.0, 0.0), i as f32, Kind::Foam);
        }
        p
    }

    #[test]
    fn sorting_by_cell_orders_the_cells_along_the_curve_and_keeps_every_particle() {
        use sph_core::grid::{cell_coord, morton96};
        let h = 0.1;
        let mut p = scattered(5000, 3.0);
        let (mut keys, mut spare) = (Vec::new(), Vec::new());
        p.sort_by_cell(h, &mut keys, &mut spare);
        // The velocity's x carries the original index: every particle is there once, with
        // its own columns.
        let mut seen: Vec<usize> = p.velocities().iter().map(|v| v.x as usize).collect();
        assert!(
            p.lifetimes()
                .iter()
                .zip(&seen)
                .all(|(&t, &i)| t == i as f32)
        );
        let codes: Vec<u128> = p
            .positions()
            .iter()
            .map(|x| {
                let c = cell_coord(x, 1.0 / h);
                morton96(c[0] as u32, c[1] as u32, c[2] as u32)
            })
            .collect();
        for k in 1..codes.len() {
            assert!(codes[k - 1] <= codes[k], "cells out of order at {k}");
            if codes[k - 1] == codes[k] {
                assert!(
                    seen[k - 1] < seen[k],
                    "a cell's particles out of order at {k}"
                );
            }
        }
        seen.sort();
        assert!(seen.iter().enumerate().all(|(k, &i)| k == i));
    }

    #[test]
    fn sorting_is_skipped_when_the_cells_need_more_than_32_bits() {
        // 2¹⁰ cells or more on an axis.
        let mut p = scattered(100, 2000.0);
        let before = p.positions().to_vec();
        p.sort_by_cell(1.0, &mut Vec::new(), &mut Vec::new());
        assert_eq!(p.positions(), &before[..]);
    }

    #[test]
    fn compaction_keeps_order_and_counts_causes() {
        let mut p = DiffuseParticles::default();
        for i in 0..10 {
            p.push(
                Vector3::new(i as f32, 0.0, 0.0),
                Vector3::zeros(),
                1.0,
                Kind::Foam,
            );
        }
        let fates = [0, 1, 0, 2, 3, 0, 0, 1, 0, 2];
        for (f, &c) in p.fates.iter_mut().zip(&fates) {
            *f = [
                Fate::Alive,
                Fate::Expired,
                Fate::LeftDomain,
                Fate::HitBoundary,
            ][c];
        }
        let removed = p.compact();
        assert_eq!(
            removed,
            Removed {
                expired: 2,
                left_domain: 2,
                hit_boundary: 1
            }
        );
        let xs: Vec<f32> = p.positions().iter().map(|x| x.x).collect();
        assert_eq!(xs, vec![0.0, 2.0, 5.0, 6.0, 8.0]);
    }

    #[test]
    fn a_million_particles_fit_in_64_mb() {
        let mut p = DiffuseParticles::default();
        for _ in 0..1_000_000 {
            p.push(Vector3::zeros(), Vector3::zeros(), 1.0, Kind::Spray);
        }
        // Growth by doubling leaves at most 2× the 30 bytes per particle.
        assert!(
            p.heap_bytes() <= 64 * 1024 * 1024,
            "{} bytes",
            p.heap_bytes()
        );
    }
}
