//! One-way advection of diffuse particles (the paper's section 4.2, Algorithm 1 lines
//! 18–26; scheme.md §3). Each diffuse particle looks up fluid neighbours through the
//! fluid's own grid; the fluid never sees it.

use crate::config::{DiffuseConfig, KindParams};
use crate::fluid::{FluidColumns, FluidState};
use crate::particles::{DiffuseParticles, Fate, Kind};
use rayon::prelude::*;
use sph_core::grid::{CellCoord, cell_coord};
use sph_core::lanes::{self, CellReach, Lane, Packed};
use sph_core::nalgebra::Vector3;
use sph_core::{Aabb, CubicSpline};
use std::cell::RefCell;

/// The kind of a diffuse particle with `n` fluid neighbours (with the fluid the walls mirror,
/// [`advect`]): spray below `thresholds[0]`,
/// bubble above `thresholds[1]`, foam in between (scheme.md §3).
#[inline]
pub fn classify(n: u32, thresholds: [u32; 2]) -> Kind {
    if n < thresholds[0] {
        Kind::Spray
    } else if n > thresholds[1] {
        Kind::Bubble
    } else {
        Kind::Foam
    }
}

/// The velocity update of eq. 24, `v + k_ext·g·Δt − k_b·g·Δt + k_cp·(ṽ_f − v)`.
#[inline]
pub fn update_velocity(
    v: &Vector3<f32>,
    fluid_velocity: &Vector3<f32>,
    gravity: &Vector3<f32>,
    p: &KindParams,
    dt: f32,
) -> Vector3<f32> {
    v + gravity * ((p.k_ext - p.k_b) * dt) + (fluid_velocity - v) * p.k_cp
}

/// Diffuse particles per rayon task: they are sorted by cell, so a task packs each cell's
/// fluid neighbourhood once for all its particles.
const CHUNK: usize = 512;

thread_local! {
    /// Fluid candidates (position, velocity) around one cell, and that cell.
    static PACKED: RefCell<(Packed<6>, Option<CellCoord>)> = RefCell::default();
}

/// The number of fluid particles within `h` of `x`, `Σ W` and `Σ W v_f` over them, from the
/// packed candidates: every candidate's kernel is evaluated, eight at a time (about a
/// quarter are neighbours, but keeping only those first by a lane permutation, as the DFSPH
/// density pass does, made the pass a fifth slower here: it has four columns to move and
/// only a kernel to save). Packing again for each eighth of a cell (half the candidates),
/// with the particles sorted by half-cell, did not pay either: 6.9–7.7 ms for the pass
/// against 6.8–6.9 (`sph bench --solver dfsph --diffuse --steps 40`). Nor did summing two
/// particles of a cell in one sweep, each block loaded once for both: 6.12–8.47 ms of
/// advection against 6.46–7.30 (`--steps 60`, alternating; README). Nor skipping the
/// kernel and sums of a block without a neighbour (36% of the blocks, 13.7 a particle, in
/// the benchmark): 6.13 and 5.96 ms of advection against 5.50 and 5.55 (`--steps 30`,
/// alternating, 2026-12-18), the branch mispredicted where a cell's candidates straddle the
/// support.
#[inline]
fn fluid_sums(kernel: &CubicSpline, x: &Vector3<f32>, pk: &Packed<6>) -> (u32, f32, Vector3<f32>) {
    let (px, py, pz) = (Lane::splat(x.x), Lane::splat(x.y), Lane::splat(x.z));
    let h2 = Lane::splat(kernel.support_radius_squared());
    let (mut n, mut sw) = (0, Lane::ZERO);
    let (mut svx, mut svy, mut svz) = (Lane::ZERO, Lane::ZERO, Lane::ZERO);
    let cols = pk
        .col(0)
        .iter()
        .zip(pk.col(1))
        .zip(pk.col(2))
        .zip(pk.col(3))
        .zip(pk.col(4))
        .zip(pk.col(5));
    for (((((&bx, &by), &bz), &bvx), &bvy), &bvz) in cols {
        let (dx, dy, dz) = (px - bx, py - by, pz - bz);
        // Products and sums, never `mul_add`: `wide` fuses it only where the target has FMA,
        // so neighbour counts and averages would depend on the CPU level built for.
        let r2 = dx * dx + dy * dy + dz * dz;
        let w = kernel.w_lanes(r2);
        n += r2.simd_lt(h2).to_bitmask().count_ones();
        sw += w;
        svx += w * bvx;
        svy += w * bvy;
        svz += w * bvz;
    }
    let v = Vector3::new(lanes::sum(svx), lanes::sum(svy), lanes::sum(svz));
    (n, lanes::sum(sw), v)
}

/// The fluid particles within `h` of `x` mirrored in the faces of `walls` within `h` of
/// it, and in each pair and the three of them (a corner), from the packed candidates: the
/// fluid a wall stands for when a diffuse particle's class is counted. A face holds the
/// fluid as more fluid would, so under water beside a wall the count is about the open
/// water's, and at the free surface beside it about the open surface's. Every mirrored
/// neighbour is a candidate already: `|x_j − m| < h` for the mirror image `m` of `x`
/// implies `|x_j − x| < h`. **\[choice\]** scheme.md §3 counts fluid neighbours only,
/// which made a bubble within `h` of a wall, half its support solid, foam: 71% of scene 1's
/// foam at 0.5 s lay on the floor and walls under some 30 m of water (a review,
/// 2026-12-18).
///
/// Only a face `x` lies within `h` of on the domain's side is used (the nearer one where a
/// thin domain puts both of an axis's faces within `h`), and only fluid on the domain's side
/// of every face used is counted: fluid a little past a face (up to the wall layer) would
/// otherwise count once as itself and once as its own image.
#[inline]
fn mirrored_neighbours(x: &Vector3<f32>, h: f32, walls: &Aabb, pk: &Packed<6>) -> u32 {
    // Per axis: the face and whether it is the upper one.
    let face: [Option<(f32, bool)>; 3] = std::array::from_fn(|a| {
        let (below, above) = (x[a] - walls.min[a], walls.max[a] - x[a]);
        let near_min = (0.0..h).contains(&below);
        let near_max = (0.0..h).contains(&above);
        match (near_min, near_max) {
            (true, true) if above < below => Some((walls.max[a], true)),
            (true, _) => Some((walls.min[a], false)),
            (false, true) => Some((walls.max[a], true)),
            (false, false) => None,
        }
    });
    if face.iter().all(Option::is_none) {
        return 0;
    }
    let h2 = Lane::splat(h * h);
    let mut n = 0;
    for mask in 1..8_usize {
        if (0..3).any(|a| mask & (1 << a) != 0 && face[a].is_none()) {
            continue;
        }
        let used = |a: usize| face[a].filter(|_| mask & (1 << a) != 0);
        // The mirror image of `x` in the chosen faces; `|x_j − m| = |m(x_j) − x|`.
        let m: [f32; 3] = std::array::from_fn(|a| match used(a) {
            Some((f, _)) => 2.0 * f - x[a],
            None => x[a],
        });
        let (px, py, pz) = (Lane::splat(m[0]), Lane::splat(m[1]), Lane::splat(m[2]));
        // The domain's side of each face used: `b ≥ min` or `b ≤ max` (no limit otherwise).
        let side = |a: usize| match used(a) {
            Some((f, false)) => (Lane::splat(f), Lane::splat(f32::INFINITY)),
            Some((f, true)) => (Lane::splat(f32::NEG_INFINITY), Lane::splat(f)),
            None => (Lane::splat(f32::NEG_INFINITY), Lane::splat(f32::INFINITY)),
        };
        let ((lx, hx), (ly, hy), (lz, hz)) = (side(0), side(1), side(2));
        for ((&bx, &by), &bz) in pk.col(0).iter().zip(pk.col(1)).zip(pk.col(2)) {
            let (dx, dy, dz) = (px - bx, py - by, pz - bz);
            let r2 = dx * dx + dy * dy + dz * dz;
            let inside = bx.simd_ge(lx)
                & bx.simd_le(hx)
                & by.simd_ge(ly)
                & by.simd_le(hy)
                & bz.simd_ge(lz)
                & bz.simd_le(hz);
            n += (r2.simd_lt(h2) & inside).to_bitmask().count_ones();
        }
    }
    n
}

/// Advances every diffuse particle by `dt`: counts its fluid neighbours within `h` (and the
/// fluid the walls stand for, [`FluidState::walls`]: mirrored in each face within `h`) and
/// classifies it, averages the fluid velocity `ṽ_f = Σ v_f W / Σ W` (eq. 23; 0 without
/// neighbours), updates its velocity (eq. 24) with its kind's constants — spray's for all
/// when `coupling` is off — and its position (eq. 25), and decays its lifetime by `k_t·Δt`
/// (eq. 29). Marks each particle's fate: expired (`t_remain < 0`), left the domain, or hit a
/// body (its path came within `2r` of one of the body's boundary particles: it is deleted
/// rather than left inside a solid; [`crate::Obstacles::path_hits`]).
///
/// The particles are expected sorted by cell (the system sorts them each step): the fluid
/// candidates around a cell are packed once ([`sph_core::lanes`]) from `columns`, the
/// fluid's own, for all the particles in it. The result does not depend on the order, only
/// the speed does.
pub fn advect(
    particles: &mut DiffuseParticles,
    fluid: &FluidState,
    columns: &FluidColumns,
    config: &DiffuseConfig,
    dt: f32,
) {
    let h = fluid.kernel.support_radius();
    let columns = columns.columns();
    let (lo, hi) = (
        Vector3::from(fluid.domain.min),
        Vector3::from(fluid.domain.max),
    );
    let g = fluid.gravity;
    let r = fluid.particle_radius;
    let inv_h = 1.0 / fluid.kernel.support_radius();
    let (x, v, life, kind, fate) = particles.columns_mut();
    x.par_chunks_mut(CHUNK)
        .zip(v.par_chunks_mut(CHUNK))
        .zip(life.par_chunks_mut(CHUNK))
        .zip(kind.par_chunks_mut(CHUNK))
        .zip(fate.par_chunks_mut(CHUNK))
        .for_each(|((((x, v), life), kind), fate)| {
            PACKED.with_borrow_mut(|(pk, packed)| {
                *packed = None;
                let rows = x.iter_mut().zip(v).zip(life).zip(kind).zip(fate);
                for ((((x, v), life), kind), fate) in rows {
                    let coord = cell_coord(x, inv_h);
                    if *packed != Some(coord) {
                        let cells = fluid.grid.cells_around(coord);
                        columns.pack_reach(fluid.grid, &cells, &CellReach::new(coord, h), pk);
                        *packed = Some(coord);
                    }
                    let (n, sum_w, sum_wv) = fluid_sums(&fluid.kernel, x, pk);
                    let k = if config.coupling {
                        let mirrored = fluid.walls.map_or(0, |w| mirrored_neighbours(x, h, &w, pk));
                        classify(n + mirrored, config.neighbours)
                    } else {
                        Kind::Spray
                    };
                    let params = match k {
                        Kind::Spray => &config.spray,
                        Kind::Foam => &config.foam,
                        Kind::Bubble => &config.bubble,
                    };
                    let fluid_velocity = if sum_w > 0.0 {
                        sum_wv / sum_w
                    } else {
                        Vector3::zeros()
                    };
                    let new_v = update_velocity(v, &fluid_velocity, &g, params, dt);
                    let new_x = *x + new_v * dt;
                    *life -= params.k_t * dt;
                    *kind = k;
                    // A lifetime that is not a number (inserted so) expires too.
                    *fate = if life.is_nan() || *life < 0.0 {
                        Fate::Expired
                    } else if (0..3).any(|a| !(new_x[a] >= lo[a] && new_x[a] <= hi[a])) {
                        // Written so that a non-finite position (a particle inserted at NaN)
                        // leaves the domain too.
                        Fate::LeftDomain
                    } else if fluid
                        .obstacles
                        .is_some_and(|o| o.path_hits(x, &new_x, 2.0 * r))
                    {
                        Fate::HitBoundary
                    } else {
                        Fate::Alive
                    };
                    *v = new_v;
                    *x = new_x;
                }
            })
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lane sums are the scalar sums in the same order, bit for bit: no fused
    /// multiply-add, so the same on every CPU level (the test fails with `mul_add` in a build
    /// for x86-64-v3).
    #[test]
    fn fluid_sums_are_the_scalar_sums_bit_for_bit() {
        let kernel = CubicSpline::new(0.04);
        let x = Vector3::new(0.31, 0.52, 0.17);
        let mut s = 7_u32;
        let mut next = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1 << 24) as f32 - 0.5
        };
        let candidates: Vec<[f32; 6]> = (0..61)
            .map(|_| {
                let d = Vector3::new(next(), next(), next()) * 0.1;
                [x.x + d.x, x.y + d.y, x.z + d.z, next(), next(), next()]
            })
            .collect();
        let mut pk = Packed::<6>::default();
        pk.start(candidates.len());
        for (k, c) in candidates.iter().enumerate() {
            pk.set(k, *c);
        }
        pk.finish(candidates.len());
        let (n, sw, sv) = fluid_sums(&kernel, &x, &pk);
        // Lane `l` sums the candidates `l, l + 8, …`; the lanes are then added in order.
        let h2 = kernel.support_radius_squared();
        let (mut count, mut w_l, mut v_l) = (0, [0.0_f32; 8], [[0.0_f32; 3]; 8]);
        for (k, c) in candidates.iter().enumerate() {
            let (dx, dy, dz) = (x.x - c[0], x.y - c[1], x.z - c[2]);
            let r2 = dx * dx + dy * dy + dz * dz;
            count += (r2 < h2) as u32;
            let w = kernel.w(r2.sqrt());
            w_l[k % 8] += w;
            for a in 0..3 {
                v_l[k % 8][a] += w * c[3 + a];
            }
        }
        let fold = |v: [f32; 8]| v.iter().fold(0.0, |s, &a| s + a);
        assert!(
            count > 5 && count < 61,
            "a mix of neighbours and others: {count}"
        );
        assert_eq!(n, count);
        assert_eq!(sw.to_bits(), fold(w_l).to_bits());
        for a in 0..3 {
            let lane = std::array::from_fn(|l| v_l[l][a]);
            assert_eq!(sv[a].to_bits(), fold(lane).to_bits(), "axis {a}");
        }
    }

    /// The images count fluid on the domain's side of the faces only, from a particle inside
    /// the domain, through the nearer face of a thin one.
    #[test]
    fn mirror_images_count_fluid_inside_the_faces() {
        let h = 0.02;
        let walls = Aabb::new([0.0; 3], [0.1, 0.1, 0.1]);
        let pack = |points: &[[f32; 3]]| {
            let mut pk = Packed::<6>::default();
            pk.start(points.len());
            for (k, p) in points.iter().enumerate() {
                pk.set(k, [p[0], p[1], p[2], 0.0, 0.0, 0.0]);
            }
            pk.finish(points.len());
            pk
        };
        let x = Vector3::new(0.05, 0.003, 0.05);
        // Fluid 3 mm above the floor is counted by its image too; fluid 2 mm past the floor
        // (in the wall layer's reach) only as itself.
        assert_eq!(
            mirrored_neighbours(&x, h, &walls, &pack(&[[0.05, 0.003, 0.05]])),
            1
        );
        assert_eq!(
            mirrored_neighbours(&x, h, &walls, &pack(&[[0.05, -0.002, 0.05]])),
            0
        );
        // A particle past a face has no image there.
        let out = Vector3::new(0.05, -0.001, 0.05);
        assert_eq!(
            mirrored_neighbours(&out, h, &walls, &pack(&[[0.05, 0.003, 0.05]])),
            0
        );
        // In a domain 3 cm thick both faces lie within h of a particle 1.8 cm up: the top,
        // 1.2 cm away, is used, not the floor.
        let thin = Aabb::new([0.0; 3], [0.1, 0.03, 0.1]);
        let mid = Vector3::new(0.05, 0.018, 0.05);
        assert_eq!(
            mirrored_neighbours(&mid, h, &thin, &pack(&[[0.05, 0.029, 0.05]])),
            1
        );
        assert_eq!(
            mirrored_neighbours(&mid, h, &thin, &pack(&[[0.05, 0.001, 0.05]])),
            0
        );
    }

    #[test]
    fn classification_thresholds() {
        let t = [6, 20];
        assert_eq!(classify(0, t), Kind::Spray);
        assert_eq!(classify(5, t), Kind::Spray);
        assert_eq!(classify(6, t), Kind::Foam);
        assert_eq!(classify(20, t), Kind::Foam);
        assert_eq!(classify(21, t), Kind::Bubble);
    }

    #[test]
    fn velocity_update_by_hand() {
        let g = Vector3::new(0.0, -10.0, 0.0);
        let bubble = KindParams {
            k_ext: 1.0,
            k_b: 5.6,
            k_cp: 0.5,
            k_t: 0.33,
        };
        let v = Vector3::new(1.0, 0.0, 0.0);
        let vf = Vector3::new(0.0, 0.0, 2.0);
        // (1−5.6)·(−10)·0.01 = +0.46 in y; 0.5·(vf − v) = (−0.5, 0, 1).
        let out = update_velocity(&v, &vf, &g, &bubble, 0.01);
        assert!(
            (out - Vector3::new(0.5, 0.46, 1.0)).norm() < 1e-6,
            "{out:?}"
        );
    }
}
