//! Diffuse particle generation (the paper's section 4.1, Algorithm 1 lines 12–17;
//! scheme.md §2).

use crate::config::{DiffuseConfig, Range, Rule};
use crate::fluid::{FluidColumns, FluidState};
use crate::rng::Stream;
use crate::wave_crest;
use rayon::prelude::*;
use sph_core::lanes::{self, LANES, Lane};
use sph_core::nalgebra::Vector3;

/// The clamp map `φ(M, m0, m1)`: 0 for `M ≤ m0`, `(M − m0)/(m1 − m0)` up to `m1`, then 1
/// (eq. 14, with the erratum that `φ_min` is the lower threshold).
#[inline]
pub fn clamp_map(m: f32, range: Range) -> f32 {
    if m <= range.min {
        0.0
    } else if m <= range.max {
        (m - range.min) / (range.max - range.min)
    } else {
        1.0
    }
}

/// Kinetic energy per unit mass, `E_i = ½|v_i|²` in J/kg (eq. 9, per unit mass as
/// scheme.md §2 **\[choice\]** chooses, so the thresholds hold at any resolution).
#[inline]
pub fn kinetic_energy(v: &Vector3<f32>) -> f32 {
    0.5 * v.norm_squared()
}

/// The approach weight `λ_ij = 1 − v̂_ij·x̂_ij` in `[0, 2]`: 2 for a pair closing head-on, 1
/// for one moving sideways, 0 for one separating (eq. 12). Zero when either vector is zero.
#[inline]
pub fn approach_weight(v_ij: &Vector3<f32>, x_ij: &Vector3<f32>) -> f32 {
    let (nv, nx) = (v_ij.norm(), x_ij.norm());
    if nv == 0.0 || nx == 0.0 {
        return 0.0;
    }
    1.0 - v_ij.dot(x_ij) / (nv * nx)
}

/// The radially symmetric weight `W^D(r) = 1 − r/h` for `r < h`, else 0 (eq. 11).
#[inline]
pub fn difference_weight(r: f32, h: f32) -> f32 {
    if r < h { 1.0 - r / h } else { 0.0 }
}

/// The reach of eq. 11's `W^D`: the kernel's smoothing length, half its support radius
/// (`2r`, one particle spacing, at the default `h = 4r`). **\[choice\]** The paper's tables
/// give `h = 1` m at 1 m spacing (Table 1), which only a smoothing length can be (a support
/// of one spacing holds no neighbour), and with its smoothing length in eq. 11 the weight
/// reaches only pairs closer than a spacing: fluid that an impact or a plunging front
/// compresses. (Table 3's `h = 4r` does not fit this reading; half the support radius is
/// used for every scene all the same.) Read as our support radius instead (scheme.md §2 as written), eq. 13 summed
/// `|v_ij|` over some 30 neighbours, and in any sheared flow every pair differs by the
/// velocity gradient times its distance: scene 1 at its default size filled its cap with
/// bubbles inside the collapsing column before the water reached the sphere (114,750 at
/// 0.5 s, no spray up to 1 s), with either solver; with the smoothing length it emits at the
/// surge's front from 0.27 s and at the sphere from about 1.2 s (`sph run dam-break-sphere
/// --duration 2 --ply DIR`, 2026-12-18: 416 particles at 0.6 s, all within 5 m behind the
/// front; 18,404 at 1.5 s, their median 6 m before the sphere's centre).
pub fn difference_reach(h: f32) -> f32 {
    0.5 * h
}

/// The velocity difference `v_i^diff = Σ_j |v_ij| λ_ij W^D_ij` over the fluid neighbours
/// `j ≠ i` within the reach of `W^D` ([`difference_reach`]: half the support radius `h`)
/// (eq. 13), with `|v_ij| λ_ij = |v_ij| − v_ij·x_ij/|x_ij|` (eq. 12 with the norms
/// multiplied out). The candidates of the 27 cells around `i` are read from
/// `columns` eight at a time, without a branch on them; each lane adds its own partial sum
/// and the lanes are added in order, so the value does not depend on the threads. (The
/// scalar loop through the grid's index order took about 1 ms of a 59,000-particle dam
/// break's step for the some 6,000 emitters that pass the energy draw. Reading only the 8 of
/// the 27 cells that a reach of half a cell can touch made no difference: generation 1.03 and
/// 0.87 ms a step against 1.01 and 0.90, `sph bench --solver dfsph --diffuse --steps 20`,
/// alternating, 2026-12-18.)
pub fn velocity_difference(fluid: &FluidState, columns: &FluidColumns, i: usize) -> f32 {
    let cols = columns.columns();
    let h = difference_reach(fluid.kernel.support_radius());
    let (xi, vi) = (fluid.positions[i], fluid.velocities[i]);
    let splat = |v: &Vector3<f32>| (Lane::splat(v.x), Lane::splat(v.y), Lane::splat(v.z));
    let ((px, py, pz), (qx, qy, qz)) = (splat(&xi), splat(&vi));
    let (h2, inv_h) = (Lane::splat(h * h), Lane::splat(1.0 / h));
    let lane = Lane::new(std::array::from_fn(|l| l as f32));
    let grid = fluid.grid;
    let mut sum = Lane::ZERO;
    for &c in grid.cells_around(grid.coord(grid.cell_of(i))).iter() {
        let range = grid.cell_range(c as usize);
        for s in range.clone().step_by(LANES) {
            let [bx, by, bz, bvx, bvy, bvz] = cols.lanes_at(s);
            let (dx, dy, dz) = (px - bx, py - by, pz - bz);
            let r2 = dx * dx + dy * dy + dz * dz;
            let inside = r2.simd_lt(h2)
                & r2.simd_gt(Lane::ZERO)
                & lane.simd_lt(Lane::splat((range.end - s) as f32));
            let (ux, uy, uz) = (qx - bvx, qy - bvy, qz - bvz);
            let r = r2.sqrt();
            let speed = (ux * ux + uy * uy + uz * uz).sqrt();
            let closing = (ux * dx + uy * dy + uz * dz) / r;
            let term = (speed - closing) * (Lane::ONE - r * inv_h);
            sum += inside.bitselect(term, Lane::ZERO);
        }
    }
    lanes::sum(sum)
}

/// The energy factor `φ(E_i)` of fluid particle `i`: an upper bound of its rate `R_D`.
#[inline]
pub fn energy_factor(fluid: &FluidState, config: &DiffuseConfig, i: usize) -> f32 {
    clamp_map(kinetic_energy(&fluid.velocities[i]), config.kinetic_energy)
}

/// The generation rate `R_D` of fluid particle `i` given its energy factor: `φ(v^diff)·φ(E)`
/// for the entropy rule (eq. 15), `φ(wave crest)·φ(E)` for the wave-crest baseline (whose
/// surface normals the caller computed).
#[inline]
pub fn rate(
    fluid: &FluidState,
    columns: &FluidColumns,
    config: &DiffuseConfig,
    normals: Option<&[Option<Vector3<f32>>]>,
    i: usize,
    energy: f32,
) -> f32 {
    if energy == 0.0 {
        return 0.0;
    }
    match (config.rule, normals) {
        (Rule::Entropy, _) => {
            let v_diff = velocity_difference(fluid, columns, i);
            energy * clamp_map(v_diff, config.velocity_difference)
        }
        (Rule::WaveCrest, Some(n)) => {
            energy * clamp_map(wave_crest::potential(fluid, n, i), config.wave_crest)
        }
        _ => 0.0,
    }
}

/// The surface normals the rule needs (the wave-crest rule only).
pub fn normals_for(
    fluid: &FluidState,
    config: &DiffuseConfig,
) -> Option<Vec<Option<Vector3<f32>>>> {
    matches!(config.rule, Rule::WaveCrest).then(|| wave_crest::surface_normals(fluid))
}

/// The generation rate `R_D` of every fluid particle (eq. 15), with the fluid's `columns`. A
/// particle with `R_D > 0` is an emitter.
pub fn emission_rates(
    fluid: &FluidState,
    columns: &FluidColumns,
    config: &DiffuseConfig,
    rates: &mut Vec<f32>,
) {
    rates.resize(fluid.len(), 0.0);
    let normals = normals_for(fluid, config);
    rates
        .par_iter_mut()
        .enumerate()
        .with_min_len(256)
        .for_each(|(i, r)| {
            *r = rate(
                fluid,
                columns,
                config,
                normals.as_deref(),
                i,
                energy_factor(fluid, config, i),
            );
        });
}

/// The number of particles an emitter releases in a step: `n_d = R_D·k_max·Δt` (eq. 16),
/// rounded down and up by one more with probability `frac(n_d)` (scheme.md §2
/// **\[choice\]**), so its expectation is exact. `u` is uniform in `[0, 1)`.
#[inline]
pub fn emission_count(rate: f32, k_max: f32, dt: f32, u: f32) -> u32 {
    let n = rate * k_max * dt;
    let whole = n.floor();
    whole as u32 + (u < n - whole) as u32
}

/// A unit vector perpendicular to the unit vector `axis`, and the third vector of the
/// right-handed frame, `n2 = axis × n1` — `n1` rotated by 90° about `axis` (Rodrigues'
/// formula, eq. 20).
pub fn emitter_frame(axis: &Vector3<f32>) -> (Vector3<f32>, Vector3<f32>) {
    // Cross with the coordinate axis least aligned with `axis` for a well-conditioned n1.
    let a = axis.abs();
    let helper = if a.x <= a.y && a.x <= a.z {
        Vector3::x()
    } else if a.y <= a.z {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let n1 = axis.cross(&helper).normalize();
    (n1, axis.cross(&n1))
}

/// A new diffuse particle of the emitter at `x_prev = x_f(t)` moving with `v_f` over `dt`,
/// from three uniform numbers (eqs. 17–22): height `H = K_h·X_h·|v_f|Δt` along `v̂_f`, angle
/// `θ = 2π·X_θ`, radius `ρ = K_r·X_r·r_V` with `r_V` the particle radius (scheme.md §2
/// **\[choice\]**). Position `x_f(t) + ρ cos θ n1 + ρ sin θ n2 + H v̂_f` (eq. 21); velocity
/// `ρ cos θ n1 + ρ sin θ n2 + v_f` (eq. 22, with the erratum `v_f` for the printed `v̂_f`: the
/// particle leaves with its emitter's velocity).
#[allow(clippy::too_many_arguments)]
pub fn place(
    x_prev: &Vector3<f32>,
    v_f: &Vector3<f32>,
    dt: f32,
    radius: f32,
    range: [f32; 2],
    x_h: f32,
    x_r: f32,
    x_theta: f32,
) -> Option<(Vector3<f32>, Vector3<f32>)> {
    let speed = v_f.norm();
    if speed == 0.0 {
        return None;
    }
    let axis = v_f / speed;
    let (n1, n2) = emitter_frame(&axis);
    let height = range[0] * x_h * speed * dt;
    let rho = range[1] * x_r * radius;
    let theta = std::f32::consts::TAU * x_theta;
    let radial = n1 * (rho * theta.cos()) + n2 * (rho * theta.sin());
    Some((x_prev + radial + axis * height, radial + v_f))
}

/// One new diffuse particle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewParticle {
    /// Position.
    pub position: Vector3<f32>,
    /// Velocity.
    pub velocity: Vector3<f32>,
    /// Remaining lifetime, in `(0, t_max]`.
    pub lifetime: f32,
}

/// Fluid particles per emission task: fixed, so that the concatenated result does not
/// depend on the thread count.
const EMIT_CHUNK: usize = 1024;

/// Where an emitter's rate comes from.
pub enum Rates<'a> {
    /// Computed beforehand (the offline pass reuses one frame's rates for many steps).
    Known(&'a [f32]),
    /// Computed on demand. The emission draw `u` is made first: with `n_d` below one, a
    /// particle emits only if `u < R_D·k_max·Δt ≤ φ(E)·k_max·Δt`, so when `u` already exceeds
    /// the energy bound the neighbour sum is skipped — the same particles result, at a
    /// fraction of the cost.
    OnDemand {
        /// The wave-crest rule's normals.
        normals: Option<&'a [Option<Vector3<f32>>]>,
        /// The fluid's columns.
        columns: &'a FluidColumns,
    },
}

/// What [`emit`] left out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Dropped {
    /// Particles over the cap.
    pub capped: u64,
    /// Particles whose place lies across a body's surface from their emitter: the segment
    /// from the emitter's position at `t` to the place comes within `2r` of a body's boundary
    /// particle, as a step's path would ([`crate::Obstacles::path_hits`]).
    pub inside_body: u64,
}

/// The particles every emitter releases in step `step` of length `dt`, in emitter order,
/// at most `room` of them (the cap). Draws are keyed by `(seed, step, emitter, draw)`, so
/// both kinds of [`Rates`] give the same particles.
///
/// **\[choice\]** When the emitters ask for `N` particles and there is room for fewer, the
/// `room` particles with the lowest thinning draws (a draw of each particle's own, keyed like
/// the others; ties go to the lower emitter and index) are kept: a uniformly random subset
/// of exactly `room`, whatever the emitters' order. Keeping the first `room` would let only
/// the emitters first in the fluid's Z-order, one corner of the flow, emit once a scene runs
/// at its cap; keeping every `N/room`-th aliases with a lattice of emitters; keeping each
/// with probability `room/N` and cutting what a high draw leaves over the room from the end
/// (as before 2026-12-17) gave the last tenth of the emitters 0.58 of the first tenth's share
/// at a room of 5 a step, which is what a scene at its cap has (a review's probe). The
/// counts are found first and only the kept particles are placed, so the memory does not
/// grow with `k_max` (the selection holds about `room` draws). A particle placed inside a
/// body is left out.
pub fn emit(
    fluid: &FluidState,
    config: &DiffuseConfig,
    rates: Rates,
    dt: f32,
    step: u64,
    room: usize,
    out: &mut Vec<NewParticle>,
) -> Dropped {
    let rates = &rates;
    // Each emitter's count, in emitter order.
    let counts: Vec<(u32, u32)> = (0..fluid.len())
        .into_par_iter()
        .step_by(EMIT_CHUNK)
        .flat_map_iter(|first| {
            (first..(first + EMIT_CHUNK).min(fluid.len())).filter_map(move |i| {
                let u = Stream::new(config.seed, step, i as u64).uniform(0);
                let r = match *rates {
                    Rates::Known(r) => r[i],
                    Rates::OnDemand { normals, columns } => {
                        let energy = energy_factor(fluid, config, i);
                        // The bound in the order `emission_count` multiplies, so that
                        // `R_D ≤ φ(E)` gives `n_d ≤ bound` after rounding too.
                        let bound = energy * config.k_max * dt;
                        if energy == 0.0 || (bound < 1.0 && u >= bound) {
                            return None;
                        }
                        rate(fluid, columns, config, normals, i, energy)
                    }
                };
                let n = if r > 0.0 {
                    emission_count(r, config.k_max, dt, u)
                } else {
                    0
                };
                (n > 0).then_some((i as u32, n))
            })
        })
        .collect();
    let asked: u64 = counts.iter().map(|&(_, n)| n as u64).sum();
    let room = room as u64;
    let thinning = |s: &Stream, i: u32, p: u32| (s.uniform(u64::MAX - p as u64).to_bits(), i, p);
    let cutoff = if asked > room {
        Some(cutoff(&counts, room as usize, |i, p| {
            thinning(&Stream::new(config.seed, step, i as u64), i, p)
        }))
    } else {
        None
    };
    let r = fluid.particle_radius;
    let chunks: Vec<(Vec<NewParticle>, Dropped)> = counts
        .par_chunks(EMIT_CHUNK)
        .map(|counts| {
            let (mut v, mut dropped) = (Vec::new(), Dropped::default());
            for &(i, n) in counts {
                let i = i as usize;
                let s = Stream::new(config.seed, step, i as u64);
                let vf = fluid.velocities[i];
                // x_f(t) = x_f(t + Δt) − Δt·v_f, with the step's velocities.
                let x_prev = fluid.positions[i] - vf * dt;
                for p in 0..n {
                    if let Some(cut) = cutoff
                        && cut.is_none_or(|cut| thinning(&s, i as u32, p) > cut)
                    {
                        dropped.capped += 1;
                        continue;
                    }
                    let p = p as u64;
                    let d = |q: u64| s.uniform(1 + 4 * p + q);
                    let Some((position, velocity)) =
                        place(&x_prev, &vf, dt, r, config.emission_range, d(0), d(1), d(2))
                    else {
                        continue;
                    };
                    if fluid
                        .obstacles
                        .is_some_and(|o| o.path_hits(&x_prev, &position, 2.0 * r))
                    {
                        dropped.inside_body += 1;
                        continue;
                    }
                    // (0, t_max]: 1 − U with U in [0, 1).
                    let lifetime = config.lifetime * (1.0 - d(3));
                    v.push(NewParticle {
                        position,
                        velocity,
                        lifetime,
                    });
                }
            }
            (v, dropped)
        })
        .collect();
    out.clear();
    let mut dropped = Dropped::default();
    for (chunk, d) in chunks {
        out.extend_from_slice(&chunk);
        dropped.capped += d.capped;
        dropped.inside_body += d.inside_body;
    }
    debug_assert!(out.len() as u64 <= room);
    dropped
}

/// The key of a thinning draw: its value's bits (which order as the values do, in [0, 1)),
/// the emitter and the particle's index there.
type DrawKey = (u32, u32, u32);

/// The `room`-th lowest of the thinning draws `draw(emitter, index)` of the particles
/// `counts` asks for (more than `room` of them): those up to it are kept. `None` for no room.
/// Only draws under a bound that `room` of them pass with near certainty are collected, the
/// bound doubled until enough do, so the selection holds about `room` keys.
fn cutoff(
    counts: &[(u32, u32)],
    room: usize,
    draw: impl Fn(u32, u32) -> DrawKey + Sync,
) -> Option<DrawKey> {
    if room == 0 {
        return None;
    }
    let asked: u64 = counts.iter().map(|&(_, n)| n as u64).sum();
    let room_f = room as f64;
    let mut bound = ((room_f + 4.0 * room_f.sqrt() + 16.0) / asked as f64).min(1.0);
    loop {
        let limit = bound as f32;
        let mut keys: Vec<DrawKey> = counts
            .par_chunks(EMIT_CHUNK)
            .flat_map_iter(|counts| {
                let draw = &draw;
                counts.iter().flat_map(move |&(i, n)| {
                    (0..n)
                        .map(move |p| draw(i, p))
                        .filter(move |k| bound >= 1.0 || f32::from_bits(k.0) < limit)
                })
            })
            .collect();
        if keys.len() >= room {
            let (_, nth, _) = keys.select_nth_unstable(room - 1);
            return Some(*nth);
        }
        bound = (2.0 * bound).min(1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn approach_weight_by_hand() {
        let x = Vector3::new(1.0, 0.0, 0.0);
        // i moves towards j (x_ij points from j to i): v_ij = −x̂ → closing head-on.
        assert_eq!(approach_weight(&Vector3::new(-2.0, 0.0, 0.0), &x), 2.0);
        assert_eq!(approach_weight(&Vector3::new(3.0, 0.0, 0.0), &x), 0.0);
        assert_eq!(approach_weight(&Vector3::new(0.0, 1.0, 0.0), &x), 1.0);
        // 60° off the line of centres, closing: 1 + cos 60° = 1.5.
        let v = Vector3::new(-0.5, 3.0_f32.sqrt() / 2.0, 0.0);
        assert!((approach_weight(&v, &x) - 1.5).abs() < 1e-6);
        assert_eq!(approach_weight(&Vector3::zeros(), &x), 0.0);
        assert_eq!(approach_weight(&x, &Vector3::zeros()), 0.0);
    }

    /// The lane sum against eq. 13 summed pair by pair in `f64` with the weights of eqs. 11
    /// and 12, on a jittered block with a shear and a converging flow, coincident pairs and
    /// a particle at rest among moving ones.
    #[test]
    fn velocity_difference_is_eq_13_pair_by_pair() {
        use sph_core::{Aabb, CubicSpline, Grid};
        let (r, h) = (0.01_f32, 0.04_f32);
        let mut s = 99_u32;
        let mut jitter = || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            ((s >> 8) as f32 / (1 << 24) as f32 - 0.5) * 0.5 * r
        };
        let mut x = Vec::new();
        for k in 0..12 * 12 * 12 {
            let (a, b, c) = (k % 12, k / 12 % 12, k / 144);
            let p = Vector3::new(a as f32, b as f32, c as f32) * (2.0 * r);
            x.push(p + Vector3::new(jitter(), jitter(), jitter()));
        }
        x[500] = x[501];
        let mut v: Vec<Vector3<f32>> = x
            .iter()
            .map(|p| Vector3::new(3.0 * p.y, -2.0 * (p.x - 0.1), 0.5))
            .collect();
        v[777] = Vector3::zeros();
        let mut grid = Grid::new(h);
        grid.build(&x);
        let fluid = FluidState {
            positions: &x,
            velocities: &v,
            densities: None,
            rest_density: 1000.0,
            grid: &grid,
            kernel: CubicSpline::new(h),
            particle_radius: r,
            particle_mass: 1.0,
            gravity: Vector3::zeros(),
            domain: Aabb::new([-1.0; 3], [1.0; 3]),
            walls: None,
            obstacles: None,
        };
        let columns = FluidColumns::of(&fluid);
        // The listed particles, and every fifth, which lie all over their cells.
        let mut summed = 0;
        for i in [0, 500, 501, 777, 900, x.len() - 1]
            .into_iter()
            .chain((0..x.len()).step_by(5))
        {
            let mut exact = 0.0_f64;
            for j in 0..x.len() {
                let (xij, vij) = (x[i] - x[j], v[i] - v[j]);
                let d = xij.norm();
                // Half the support radius, written out.
                if j != i && d > 0.0 && d < 0.5 * h {
                    let w = approach_weight(&vij, &xij) * difference_weight(d, 0.5 * h);
                    exact += (vij.norm() * w) as f64;
                }
            }
            let got = velocity_difference(&fluid, &columns, i) as f64;
            summed += (exact > 0.0) as usize;
            assert!(
                (got - exact).abs() <= 1e-5 * exact,
                "particle {i}: {got} against {exact}"
            );
        }
        assert!(
            summed > 300,
            "only {summed} particles had moving neighbours"
        );
    }

    #[test]
    fn clamp_map_at_and_around_its_edges() {
        let r = Range { min: 2.0, max: 7.0 };
        assert_eq!(clamp_map(1.0, r), 0.0);
        assert_eq!(clamp_map(2.0, r), 0.0);
        assert!((clamp_map(2.0 + 1e-3, r) - 2e-4).abs() < 1e-6);
        assert_eq!(clamp_map(4.5, r), 0.5);
        assert_eq!(clamp_map(7.0, r), 1.0);
        assert_eq!(clamp_map(7.5, r), 1.0);
    }

    #[test]
    fn difference_weight_by_hand() {
        assert_eq!(difference_weight(0.0, 2.0), 1.0);
        assert_eq!(difference_weight(0.5, 2.0), 0.75);
        assert_eq!(difference_weight(2.0, 2.0), 0.0);
        assert_eq!(difference_weight(3.0, 2.0), 0.0);
    }

    #[test]
    fn mean_emission_count_is_exact() {
        // R_D = 0.7, k_max = 30, Δt = 0.01: n_d = 0.21 on average.
        let n = 400_000u64;
        let total: u64 = (0..n)
            .map(|i| emission_count(0.7, 30.0, 0.01, Stream::new(3, i, 0).uniform(0)) as u64)
            .sum();
        let mean = total as f64 / n as f64;
        // Bernoulli(0.21): standard error √(0.21·0.79/n) ≈ 6.4e-4.
        assert!((mean - 0.21).abs() < 5.0 * 6.5e-4, "mean {mean}");
        // n_d = 2.5: always 2 or 3.
        for i in 0..1000 {
            let c = emission_count(1.0, 250.0, 0.01, Stream::new(3, i, 0).uniform(0));
            assert!(c == 2 || c == 3);
        }
        assert_eq!(emission_count(0.0, 250.0, 0.01, 0.0), 0);
    }

    #[test]
    fn emitter_frame_is_orthonormal_and_right_handed() {
        for v in [
            Vector3::new(1.0_f32, 0.0, 0.0),
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::new(0.3, 0.4, -0.2),
            Vector3::new(-5.0, 1e-3, 2.0),
        ] {
            let a = v.normalize();
            let (n1, n2) = emitter_frame(&a);
            for (p, q) in [(a, n1), (a, n2), (n1, n2)] {
                assert!(p.dot(&q).abs() < 1e-6);
            }
            for u in [n1, n2] {
                assert!((u.norm() - 1.0).abs() < 1e-6);
            }
            assert!((n1.cross(&n2) - a).norm() < 1e-6);
        }
    }

    /// A particle placed with the stream's first three draws.
    fn placed(
        s: Stream,
        x0: &Vector3<f32>,
        v: &Vector3<f32>,
        dt: f32,
        r: f32,
        range: [f32; 2],
    ) -> (Vector3<f32>, Vector3<f32>) {
        place(
            x0,
            v,
            dt,
            r,
            range,
            s.uniform(0),
            s.uniform(1),
            s.uniform(2),
        )
        .unwrap()
    }

    #[test]
    fn emitted_particles_lie_in_the_cylinder() {
        let x0 = Vector3::new(1.0, 2.0, 3.0);
        let v = Vector3::new(2.0, -1.0, 0.5);
        let (dt, r, range) = (0.01_f32, 0.05_f32, [3.0_f32, 2.0_f32]);
        let axis = v.normalize();
        let height = range[0] * v.norm() * dt;
        let radius = range[1] * r;
        for i in 0..2000 {
            let (x, vd) = placed(Stream::new(9, i, 1), &x0, &v, dt, r, range);
            let d = x - x0;
            let along = d.dot(&axis);
            let across = (d - axis * along).norm();
            assert!((-1e-6..=height + 1e-6).contains(&along), "height {along}");
            assert!(across <= radius + 1e-6, "radius {across}");
            // The velocity is the emitter's plus the same radial offset (eq. 22).
            assert!(((vd - v) - (d - axis * along)).norm() < 1e-5);
        }
        assert!(place(&x0, &Vector3::zeros(), dt, r, range, 0.5, 0.5, 0.5).is_none());
    }

    #[test]
    fn emitted_particles_fill_the_cylinder_as_eqs_17_to_19_draw_them() {
        // H = K_h·X_h·|v|Δt and ρ = K_r·X_r·r with X uniform: both uniform over their whole
        // range (mean half of it, maximum at its end), θ uniform around the axis.
        let x0 = Vector3::new(-1.0, 0.5, 2.0);
        let v = Vector3::new(-0.4, 3.0, 1.2);
        let (dt, r, range) = (0.004_f32, 0.02_f32, [20.0_f32, 8.5_f32]);
        let axis = v.normalize();
        let (n1, n2) = emitter_frame(&axis);
        let (height, radius) = (range[0] * v.norm() * dt, range[1] * r);
        let n = 20_000;
        let (mut h_sum, mut r_sum, mut h_max, mut r_max) = (0.0_f64, 0.0_f64, 0.0_f32, 0.0_f32);
        let (mut cos_sum, mut sin_sum) = (0.0_f64, 0.0_f64);
        for i in 0..n {
            let (x, _) = placed(Stream::new(5, i, 2), &x0, &v, dt, r, range);
            let d = x - x0;
            let along = d.dot(&axis) / height;
            let radial = d - axis * d.dot(&axis);
            let across = radial.norm() / radius;
            h_sum += along as f64;
            r_sum += across as f64;
            h_max = h_max.max(along);
            r_max = r_max.max(across);
            if across > 1e-3 {
                cos_sum += (radial.dot(&n1) / radial.norm()) as f64;
                sin_sum += (radial.dot(&n2) / radial.norm()) as f64;
            }
        }
        let n = n as f64;
        // Uniform on [0, 1]: standard error √(1/12n); cos θ and sin θ: √(1/2n).
        let (se_u, se_angle) = ((1.0 / (12.0 * n)).sqrt(), (0.5 / n).sqrt());
        assert!(
            (h_sum / n - 0.5).abs() < 5.0 * se_u,
            "mean height {}",
            h_sum / n
        );
        assert!(
            (r_sum / n - 0.5).abs() < 5.0 * se_u,
            "mean radius {}",
            r_sum / n
        );
        // P(max of n uniforms < 1 − 10⁻³) = (1 − 10⁻³)ⁿ ≈ 2·10⁻⁹.
        assert!(h_max > 0.999 && h_max <= 1.0 + 1e-5, "highest {h_max}");
        assert!(r_max > 0.999 && r_max <= 1.0 + 1e-5, "widest {r_max}");
        assert!((cos_sum / n).abs() < 5.0 * se_angle && (sin_sum / n).abs() < 5.0 * se_angle);
    }
}
