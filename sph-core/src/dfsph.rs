//! Divergence-free SPH (Bender & Koschier 2015, "Divergence-free smoothed particle
//! hydrodynamics", SCA; 2017, "Divergence-free SPH for incompressible and viscous fluids",
//! IEEE TVCG 23(3)), the second pressure solver of [`crate::Solver`], in a split form.
//! Pressure is not an equation of state but the solution of two constraints per step:
//!
//! 1. the *velocity projection* makes the velocity field after gravity and viscosity
//!    divergence-free, `Dρ_i/Dt = 0` (2017, §4.2, Algorithm 2), on the particles inside the
//!    fluid;
//! 2. the *constant-density solve* then removes the compression that remains, so that the
//!    density predicted at the step's end is the rest density, `(ρ*_i − ρ0)⁺ = 0` (2017,
//!    §4.3, Algorithm 3).
//!
//! Notation, in `sph-core`'s units. A pressure is carried as `k_i = p_i/ρ_i²`. The velocity
//! change of pressures `k` over a step `Δt` is (2017, eq. 9, with Akinci 2012's boundary
//! term, which mirrors a particle's own pressure into the wall)
//!
//! `Δv_i = −Δt (Σ_j m (k_i + k_j) ∇W_ij + Σ_b Ψ_b k_i ∇W_ib) = −Δt (k_i S_i + m Σ_j k_j ∇W_ij)`
//!
//! with `S_i = Σ_j m ∇W_ij + Σ_b Ψ_b ∇W_ib`, constant while the positions are. The rate of
//! density change is `Dρ_i/Dt = Σ_j m v_ij·∇W_ij + Σ_b Ψ_b v_ib·∇W_ib` (2017, eq. 10). The map
//! `A` from pressures to `−Δt·D(Δρ_i)/Dt` of their velocity changes is the discrete
//! divergence of the discrete pressure gradient: symmetric positive semi-definite, with
//! diagonal `D_i = |S_i|² + Σ_j |m ∇W_ij|²` (the papers' `ρ_i/α_i`, eqs. 11–12). Both solves
//! find their pressures by conjugate gradients preconditioned with `D`.
//!
//! Choices the papers leave open (**\[choice\]**, each measured against the hydrostatic
//! column, the Martin–Moyce surge front and the tank's weight of `tests/`; README, DFSPH):
//! - *Split solve.* The paper's order (divergence solve on the step's start velocities, then
//!   the density solve) left a tall column at rest moving and compressed at steps of
//!   3–4.5 ms, also in a plain textbook implementation. Here the projection acts on the
//!   velocities *after* gravity and viscosity, warm-started with the last step's pressure
//!   (applied in the same pass as the viscosity), and the density solve starts from zero.
//! - *Conjugate gradients*, not the papers' Jacobi updates: Jacobi's iterations grow with the
//!   square of a column's height, CG's with its height. Each solve is a projected CG: a
//!   particle whose pressure ends negative leaves the active set at pressure 0 and the solve
//!   restarts on the rest, at most [`ROUNDS`] times, so fluid never pulls at a free surface.
//! - *Which particles the projection acts on:* those with at least [`MIN_NEIGHBOURS`]
//!   neighbours (fluid and boundary, themselves included; SPlisHSPlasH uses the same count)
//!   and a density of at least [`ACTIVE_DENSITY`]`·ρ0`. At a free surface and in spray the
//!   velocity field diverges legitimately; without the density gate the Martin–Moyce front
//!   ran 17% ahead of the measurements (9.1% with it, WCSPH 8.8%). The warm start is zeroed
//!   on the particles outside that set, or stale pressure carries the front ahead (15%).
//! - *Half the drift correction is kept* ([`DRIFT_KEPT`]). The positions move with the
//!   density solve's whole velocity change, but only half of it stays in the velocities.
//!   Kept whole, as in the papers, it is one of the three things that put the Martin–Moyce
//!   front 17% ahead (with the density gate above and WCSPH's unbounded viscosity);
//!   dropped (a pure position correction), the density solve no longer converges at
//!   3–4.5 ms, because the kept expansion is what warm-starts it. This is not physics:
//!   positions and velocities then disagree by half the correction, which takes kinetic
//!   energy out of the flow, a numerical damping. It, the density gate and the step bound
//!   were chosen against the hydrostatic column, the Martin–Moyce front and the tank's
//!   weight, so those tests guard the choices rather than validate them independently.
//!   The held-out sloshing test (`tests/tests/sloshing.rs`) shows the cost: the tank's first
//!   mode runs 3.8% fast at every resolution tried (3.2–4.7% since the first step keeps none
//!   of its correction, `World`), 2.0% with the drift kept whole, where
//!   WCSPH converges to 0.7% (2026-12-17).
//! - *Step bound* `Δt ≤` [`STEP_BOUND`]`·√(d/|g|)` besides the CFL condition without the
//!   speed of sound: the column passes every check at 2.78 ms (`d` = 1 cm) and at 4.17 ms
//!   (`d` = 2.5 cm), and fails at 3.33 ms and 5.0 ms; 0.09 lies between at both spacings.
//! - The artificial viscosity and wall friction are WCSPH's own (the same force pass). The
//!   Newtonian viscosity, fluid and boundary, is WCSPH's Laplacian too, but solved
//!   implicitly after the force pass (`viscosity_solve`), so that it sets no bound on the
//!   step: with an explicit term, the short steps a viscous fluid needs turn DFSPH's density
//!   errors into spurious speeds (the density solve removes an error within one step, with
//!   a velocity of that error over `Δt`: a block at rest reached 1.8 m/s in its first step at
//!   `Δt` = 5·10⁻⁵ s and 18 m/s at 5·10⁻⁶ s, 2026-12-17).
//!
//! Each step builds per-particle lists of fluid neighbours with their `∇W_ij`, so the
//! solves' two gathers per iteration read one index and one stored gradient per neighbour
//! rather than searching the grid, and so does the fluid part of the force pass before them
//! (`add_fluid_forces`: 30.4 s for `sph bench --solver dfsph --duration 1` against 34.5 and
//! 35.2 s through the grid's lane pass, alternating, 2026-12-17). Every pass gathers, like
//! WCSPH's: results do not depend on the number of threads, and the solvers' sums are added
//! per fixed chunk, in chunk order.
//! The pass that builds the lists packs the candidates within reach of each cell once (as
//! [`crate::lanes`] does); each particle keeps those inside its support eight at a time with
//! a lane permutation ([`lanes::compress`]) and evaluates the kept kernels eight at a time.
//! Against the scalar pass it replaced, the density phase of `sph bench --solver dfsph
//! --duration 0.3` went from 31.7–31.9 to 17.0–17.2 ms a step (2026-12-17) in three steps: a
//! branch-free filter over the unpacked candidates (28.4–29.3), packing per cell (19.1–24.5),
//! the permutation. Tried the same day and not kept: permuting the offsets `x_i − x_j` as well,
//! so that the lanes compute `∇W_ij` (20.8–24.2 against 16.5–20.4); skipping blocks without a
//! hit (no change). An earlier lane version that took the list entries out of the lanes one
//! mask bit at a time took 26.8% and 26.6% of a step against the scalar pass's 26.2% and
//! 24.2% (2026-12-16).
//!
//! The solves' gathers read the lists with scalar loads, in two (velocity change) and four
//! (density rate) independent sums to shorten the chains of dependent additions. Both scale
//! with the threads (one thread: 95.6 ms of forces a step, two: 46.7), so they are bound by
//! instructions, not memory. Not kept (`sph bench --solver dfsph --duration 0.3`,
//! 2026-12-17): AVX2 gather instructions over lists padded to whole lanes, one array a
//! coordinate (forces 73.8–76.9 ms a step against 61.2–65.0); one 16-byte record a neighbour
//! instead of two arrays (63.8–64.8 against 60.0–62.2). A CG update is four passes over the
//! fluid (velocity change; product with `d·q`; update with the error and `r·z`; direction) and
//! a round starts with one (rate, residual, set, direction, error, `r·z`).

use crate::CubicSpline;
use crate::Grid;
use crate::lanes::{self, CellReach, GridColumns, LANES, Lane, Packed};
use crate::wcsph::{MIN_CHUNK, Neighbourhood, Params};
use nalgebra::Vector3;
use rayon::prelude::*;
use std::cell::RefCell;

/// Particles per rayon task and per neighbour list.
const CHUNK: usize = 512;

/// Neighbours (the particle itself and boundary particles included) below which a particle
/// counts as at the free surface and the velocity projection leaves it alone.
pub const MIN_NEIGHBOURS: u32 = 20;

/// Density, as a fraction of `ρ0`, below which the velocity projection leaves a particle
/// alone.
pub const ACTIVE_DENSITY: f32 = 0.99;

/// The share of the density solve's velocity change that stays in the velocities.
pub const DRIFT_KEPT: f32 = 0.5;

/// The density solve's tolerance in a world's first step, which keeps none of its velocity
/// change (`World`'s first step): it removes the starting lattice's compression there
/// rather than leave it for later steps, which keep a share of theirs. **\[choice\]**
/// 10⁻⁶, a hundredth of the default tolerance: 53–73 CG updates in that step for the
/// reference dam break at `r` = 4 cm and scene 2 at 1 and 2 m, after which the largest
/// density error was 0.01%, 0.15% and 0.62% (2026-12-17); 10⁻⁷ gave the same speeds at the
/// cap of 100. A solve that reaches [`crate::Dfsph::max_iterations`] first stops there.
pub const START_DENSITY_TOLERANCE: f32 = 1e-6;

/// `λ` of the step bound `Δt ≤ λ·√(d/|g|)`.
pub const STEP_BOUND: f32 = 0.09;

/// The largest density error, as a fraction of `ρ0`, that a step may start with at its full
/// length: a step that starts with a larger error `e` is shortened to `ERROR_GUARD/e` of
/// it (**\[choice\]**; the idea is Ihmsen et al. 2010's, who shorten PCISPH's step when its
/// density error grows). The solves' tolerances are on the mean error (and the largest,
/// [`WORST_DENSITY_ERROR`]), but a compression the solve cannot reach stays: fluid caught under a body that settles on the floor, pressed
/// between the body's boundary particles and the floor's, whose own pressure gradient
/// cancels there, and which only shorter steps let the flow squeeze out. A 0.256 kg box
/// (8 cm, 500 kg/m³) in a collapsing 0.2 × 0.3 × 0.2 m column at `r` = 1 cm landed on the floor
/// under the water, and the largest error went 0.5% → 9.1% → 21% → 19% → 32% in four steps
/// of 3.2–4.1 ms, failing the step at the default 30% bound; with the guard it peaks at
/// 11% and the run goes on (`tests/tests/rigid_coupling.rs`, found by a review,
/// 2026-12-18). The reference dam break at `r` = 12.5 mm starts 7 of its first 710 steps
/// above 5% (8.5% at most, at the impact), so it changes there only: 707 steps for 1.5 s
/// with the guard.
pub const ERROR_GUARD: f32 = 0.05;

/// The largest predicted density error, as a fraction of `ρ0`, that the density solve
/// leaves at any one particle (**\[choice\]**), beside its tolerance on the mean. With the
/// mean alone, one particle compressed far more than the rest moved the mean by too little to
/// start a solve: in scene 3 at its default size (`sph run falling-bodies --solver dfsph`),
/// a particle with four fluid neighbours falling at `g` onto a floating cylinder's boundary
/// particle went from 10% to 30% over twenty steps without one density update, and the run
/// failed at 3.99 s (2026-12-18).
pub const WORST_DENSITY_ERROR: f32 = 0.01;

/// Restarts of a projected CG solve when particles leave its active set.
pub const ROUNDS: usize = 4;

/// What the density pass leaves for the rest of a step: constant while the positions are.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Geometry {
    /// `S_i = Σ_j m ∇W_ij + Σ_b Ψ_b ∇W_ib`.
    pub grad_sum: Vector3<f32>,
    /// `1/D_i`; 0 for a particle without neighbours.
    pub factor: f32,
    /// `Σ_b Ψ_b v_b·∇W_ib` over the moving boundary particles.
    pub body_flux: f32,
    /// Whether the velocity projection acts on the particle.
    pub interior: bool,
}

/// One chunk's neighbour lists: the fluid neighbours `j ≠ i` of each of its particles
/// within the support, and `∇W_ij` (16 bytes a neighbour). Measured on the first 0.3 s of
/// the reference dam break (`sph bench --solver dfsph --duration 0.3`) and not kept:
/// storing `W'(r_ij)/r_ij` alone and recomputing `x_i − x_j` halves the lists' memory but
/// took 33.9 s against 29.4 s; shrinking the lists after each build, or growing them by a
/// quarter instead of doubling, raised the peak memory (1,008 and 903 bytes a fluid
/// particle against 845: the allocator keeps the blocks each reallocation frees). Rounding
/// `∇W_ij` to 16-bit fixed point (10 bytes a neighbour; odd rounding keeps the operator
/// symmetric) took the peak from 736 to 572 bytes but made no step faster
/// (`sph bench --solver dfsph --steps 40`: forces 201 and 203 ms against 197 and 199; the
/// density pass 16 ms slower), and put the density rate 2.9% off its brute-force derivative,
/// where the unit test's bound is 1% (2026-12-16).
#[derive(Clone, Debug, Default)]
struct ChunkList {
    /// Where each particle's neighbours begin in `j`; one more entry than particles.
    start: Vec<u32>,
    j: Vec<u32>,
    grad: Vec<[f32; 3]>,
}

/// The solver's per-particle arrays, kept between steps so that a step allocates nothing
/// once the lists have grown to the fluid's neighbour count.
#[derive(Clone, Debug, Default)]
pub(crate) struct Scratch {
    pub geometry: Vec<Geometry>,
    /// CG's search direction.
    direction: Vec<f32>,
    /// CG's `A d`, or a rate of density change.
    product: Vec<f32>,
    /// CG's residual; after the solves the pressure the bodies feel.
    residual: Vec<f32>,
    /// Whether a particle takes part in the solve under way.
    active: Vec<bool>,
    /// The density solve's pressure.
    drift: Vec<f32>,
    /// Velocities at the step's start, for the reported acceleration and the wall friction.
    pub start_velocity: Vec<Vector3<f32>>,
    /// Velocities after the projection; after a step, the velocities the positions moved
    /// with ([`crate::World::step_velocities`]).
    pub projected: Vec<Vector3<f32>>,
    lists: Vec<ChunkList>,
    /// The fluid's positions and indices in grid order, for the density pass's packing.
    columns: GridColumns<4>,
    /// The implicit viscosity's arrays; empty without a Newtonian viscosity.
    pub viscous: ViscousScratch,
}

/// The implicit viscosity solve's per-particle arrays ([`viscosity_solve`]).
#[derive(Clone, Debug, Default)]
pub(crate) struct ViscousScratch {
    /// The solution: the velocities at which the step's viscous forces act.
    pub solution: Vec<Vector3<f32>>,
    residual: Vec<Vector3<f32>>,
    direction: Vec<Vector3<f32>>,
    product: Vec<Vector3<f32>>,
    /// The inverse of each particle's 3 × 3 diagonal block of the system.
    inverse: Vec<Sym3>,
    /// The boundary's part: `M_i = Σ_b c_ib ∇W_ib x_ibᵀ` and `q_i = Σ_b c_ib (g_b·x_ib) ∇W_ib`.
    wall: Vec<(Sym3, Vector3<f32>)>,
    /// The last solve's velocity change `u − v*`, where the next solve starts (`u = v* +
    /// warm`); empty where there is none yet (the first step, after fluid was removed). It
    /// is state, not scratch: it moves with the particles when they are re-sorted and is
    /// kept in checkpoints.
    pub warm: Vec<Vector3<f32>>,
}

/// A symmetric 3 × 3 matrix: `xx, yy, zz, xy, xz, yz`.
#[derive(Clone, Copy, Debug, Default)]
struct Sym3([f32; 6]);

impl Sym3 {
    const IDENTITY: Sym3 = Sym3([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);

    /// `c·a bᵀ` for parallel `a` and `b` (symmetric then): `∇W_ij x_ijᵀ`.
    #[inline(always)]
    fn outer(c: f32, a: &Vector3<f32>, b: &Vector3<f32>) -> Sym3 {
        Sym3([
            c * a.x * b.x,
            c * a.y * b.y,
            c * a.z * b.z,
            c * a.x * b.y,
            c * a.x * b.z,
            c * a.y * b.z,
        ])
    }

    #[inline(always)]
    fn add(&mut self, o: &Sym3, scale: f32) {
        for (a, b) in self.0.iter_mut().zip(&o.0) {
            *a += scale * b;
        }
    }

    #[inline(always)]
    fn mul(&self, v: &Vector3<f32>) -> Vector3<f32> {
        let [xx, yy, zz, xy, xz, yz] = self.0;
        Vector3::new(
            xx * v.x + xy * v.y + xz * v.z,
            xy * v.x + yy * v.y + yz * v.z,
            xz * v.x + yz * v.y + zz * v.z,
        )
    }

    /// The inverse by cofactors, in `f64`; the identity for a singular matrix (which an SPD
    /// diagonal block `I + …` never is).
    fn inverse(&self) -> Sym3 {
        let [xx, yy, zz, xy, xz, yz] = self.0.map(f64::from);
        let (cxx, cyy, czz) = (yy * zz - yz * yz, xx * zz - xz * xz, xx * yy - xy * xy);
        let (cxy, cxz, cyz) = (xz * yz - xy * zz, xy * yz - xz * yy, xy * xz - xx * yz);
        let det = xx * cxx + xy * cxy + xz * cxz;
        if !(det.is_finite() && det > 0.0) {
            return Sym3::IDENTITY;
        }
        Sym3([cxx, cyy, czz, cxy, cxz, cyz].map(|c| (c / det) as f32))
    }
}

impl Scratch {
    /// Sizes the arrays for `n` fluid particles.
    pub fn resize(&mut self, n: usize) {
        self.geometry.resize(n, Geometry::default());
        self.direction.resize(n, 0.0);
        self.product.resize(n, 0.0);
        self.residual.resize(n, 0.0);
        self.active.resize(n, false);
        self.drift.resize(n, 0.0);
        self.start_velocity.resize(n, Vector3::zeros());
        self.projected.resize(n, Vector3::zeros());
        self.lists
            .resize_with(n.div_ceil(CHUNK), ChunkList::default);
    }

    /// Sizes the implicit viscosity's arrays for `n` fluid particles, with the boundary's
    /// part where `walls`.
    pub fn resize_viscous(&mut self, n: usize, walls: bool) {
        let v = &mut self.viscous;
        v.solution.resize(n, Vector3::zeros());
        v.residual.resize(n, Vector3::zeros());
        v.direction.resize(n, Vector3::zeros());
        v.product.resize(n, Vector3::zeros());
        v.inverse.resize(n, Sym3::default());
        v.wall.resize(if walls { n } else { 0 }, Default::default());
        if v.warm.len() != n {
            v.warm.clear();
        }
    }

    /// The pressure `k` the bodies feel over the step, the projection's total `pressure`
    /// plus the kept share of the density solve's, and the step's start velocities, at
    /// which the force pass applied the wall friction, and the implicit viscosity's solution
    /// (empty without it), at which the viscous solve applied the Newtonian wall term.
    pub fn body_pressure(
        &mut self,
        pressure: &[f32],
        kept: f32,
    ) -> (&[f32], &[Vector3<f32>], &[Vector3<f32>]) {
        self.residual
            .par_iter_mut()
            .zip(pressure.par_iter().zip(self.drift.par_iter()))
            .with_min_len(MIN_CHUNK)
            .for_each(|(out, (k, d))| *out = k + kept * d);
        (&self.residual, &self.start_velocity, &self.viscous.solution)
    }
}

thread_local! {
    /// The density pass's candidates of the cell under way and the hits of the particle
    /// under way.
    static DENSITY_SCRATCH: RefCell<DensityScratch> = RefCell::default();
}

#[derive(Default)]
struct DensityScratch {
    /// The cell the candidates were packed for.
    cell: Option<usize>,
    /// Fluid candidates within reach of the cell: position and index (as `f32` bits).
    fluid: Packed<4>,
    /// The same for each boundary layer.
    boundary: [Packed<4>; 2],
    hits: Hits,
}

/// Packs the candidates of `grid`'s `cells` within `reach`: position and index.
fn pack_reach(
    grid: &Grid,
    cells: &[u32],
    xs: &[Vector3<f32>],
    reach: &CellReach,
    pk: &mut Packed<4>,
) {
    pk.start(grid.count_points_in(cells));
    // Every candidate is written and only those within reach are kept: no branch on them.
    let mut k = 0;
    grid.for_each_point_in(cells, |j| {
        let xj = xs[j];
        pk.set(k, [xj.x, xj.y, xj.z, f32::from_bits(j as u32)]);
        k += reach.holds(&xj) as usize;
    });
    pk.finish(k);
}

/// Candidates within the support of one particle: index, squared distance, then `W` and
/// `W'/r` from the lanes.
#[derive(Default)]
struct Hits {
    /// Indices, as `f32` bits.
    j: Vec<f32>,
    r2: Vec<f32>,
    w: Vec<f32>,
    g: Vec<f32>,
}

impl Hits {
    /// Keeps the packed candidates within the support of `xi`, eight distances at a time
    /// and without a branch on them: the lanes inside are permuted to the end of the kept
    /// ones ([`lanes::compress`]). Returns how many were kept.
    #[inline(always)]
    fn filter(&mut self, pk: &Packed<4>, xi: &Vector3<f32>, h2: f32) -> usize {
        let room = pk.len() + 2 * LANES;
        if self.j.len() < room {
            self.j.resize(room, 0.0);
            self.r2.resize(room, 0.0);
            self.w.resize(room, 0.0);
            self.g.resize(room, 0.0);
        }
        let (js, r2s) = (&mut self.j[..room], &mut self.r2[..room]);
        let (px, py, pz) = (Lane::splat(xi.x), Lane::splat(xi.y), Lane::splat(xi.z));
        let h2 = Lane::splat(h2);
        let cols = pk
            .col(0)
            .iter()
            .zip(pk.col(1))
            .zip(pk.col(2))
            .zip(pk.col(3));
        let mut n = 0;
        for (((&bx, &by), &bz), bj) in cols {
            let (dx, dy, dz) = (px - bx, py - by, pz - bz);
            let r2 = dx * dx + dy * dy + dz * dz;
            let mask = r2.simd_lt(h2).to_bitmask();
            n += lanes::compress([*bj, r2], mask, [&mut js[n..], &mut r2s[n..]]);
        }
        n
    }

    /// `W` and `W'/r` of the first `n` hits, eight at a time; returns `Σ W`.
    #[inline(always)]
    fn kernels(&mut self, kernel: &CubicSpline, n: usize, h2: f32) -> f32 {
        let blocks = n.div_ceil(LANES);
        // Padding outside the support: both kernels vanish there.
        self.r2[n..blocks * LANES].fill(4.0 * h2);
        let mut sum = Lane::ZERO;
        for b in 0..blocks {
            let at = b * LANES..(b + 1) * LANES;
            let r2 = Lane::new(self.r2[at.clone()].try_into().expect("a lane"));
            let w = kernel.w_lanes(r2);
            sum += w;
            self.w[at.clone()].copy_from_slice(w.as_array());
            self.g[at].copy_from_slice(kernel.grad_over_r_lanes(r2).as_array());
        }
        lanes::sum(sum)
    }
}

/// Density by summation (WCSPH's, the paper's eq. 5 with Akinci's boundary term), the
/// geometry of the step (`S_i`, `1/D_i`, the moving bodies' flux, the projection's set) and
/// the neighbour lists, in one pass over the grid. The candidates within reach of each cell
/// are packed once for its particles ([`crate::lanes`]); each particle keeps those within
/// its support eight at a time ([`Hits::filter`]), evaluates their kernels eight at a time,
/// then writes its list.
pub(crate) fn density_geometry(
    p: &Params,
    nb: &Neighbourhood,
    x: &[Vector3<f32>],
    density: &mut [f32],
    s: &mut Scratch,
) {
    let m = p.mass;
    let min_density = ACTIVE_DENSITY * p.rest_density;
    s.columns.gather(nb.fluid, |i| {
        let xi = x[i];
        [xi.x, xi.y, xi.z, f32::from_bits(i as u32)]
    });
    let columns = &s.columns;
    density
        .par_chunks_mut(CHUNK)
        .zip(s.geometry.par_chunks_mut(CHUNK))
        .zip(s.lists.par_iter_mut())
        .enumerate()
        .for_each(|(chunk, ((rho, geo), list))| {
            DENSITY_SCRATCH.with_borrow_mut(|sc| {
                sc.cell = None;
                list.start.clear();
                list.j.clear();
                list.grad.clear();
                list.start.push(0);
                let mut cells = nb.fluid.walk_cells();
                for (k, (rho, geo)) in rho.iter_mut().zip(geo.iter_mut()).enumerate() {
                    let i = chunk * CHUNK + k;
                    let cell = cells.cell_of(i);
                    if sc.cell != Some(cell) {
                        let coord = nb.fluid.coord(cell);
                        let reach = CellReach::new(coord, p.h);
                        let block = nb.fluid.cells_around(coord);
                        columns.pack_reach(nb.fluid, &block, &reach, &mut sc.fluid);
                        for (layer, pk) in nb.boundary.iter().zip(&mut sc.boundary) {
                            let block = layer.grid.cells_around(coord);
                            pack_reach(layer.grid, &block, layer.x, &reach, pk);
                        }
                        sc.cell = Some(cell);
                    }
                    let hits = &mut sc.hits;
                    let xi = x[i];
                    let n = hits.filter(&sc.fluid, &xi, p.h2);
                    let w = hits.kernels(&p.kernel, n, p.h2);
                    let mut count = n as u32;
                    let (mut sf, mut sq) = (Vector3::zeros(), 0.0_f32);
                    for (&j, &g) in hits.j[..n].iter().zip(&hits.g[..n]) {
                        let j = j.to_bits();
                        if j as usize != i {
                            let g = (xi - x[j as usize]) * g;
                            sf += g;
                            sq += g.norm_squared();
                            list.j.push(j);
                            list.grad.push([g.x, g.y, g.z]);
                        }
                    }
                    let (mut wb, mut sb, mut flux) = (0.0_f32, Vector3::zeros(), 0.0_f32);
                    for (layer, pk) in nb.boundary.iter().zip(&sc.boundary) {
                        if pk.is_empty() {
                            continue;
                        }
                        let n = hits.filter(pk, &xi, p.h2);
                        if n == 0 {
                            continue;
                        }
                        hits.kernels(&p.kernel, n, p.h2);
                        count += n as u32;
                        let moving = !layer.v.is_empty();
                        for k in 0..n {
                            let b = hits.j[k].to_bits() as usize;
                            let psi = p.rest_density * layer.volume[b];
                            wb += psi * hits.w[k];
                            let g = (xi - layer.x[b]) * (psi * hits.g[k]);
                            sb += g;
                            if moving {
                                flux += layer.v[b].dot(&g);
                            }
                        }
                    }
                    list.start.push(list.j.len() as u32);
                    let grad_sum = sf * m + sb;
                    let d = grad_sum.norm_squared() + m * m * sq;
                    *rho = m * w + wb;
                    *geo = Geometry {
                        grad_sum,
                        factor: if d > 0.0 { 1.0 / d } else { 0.0 },
                        body_flux: flux,
                        interior: count >= MIN_NEIGHBOURS && *rho >= min_density,
                    };
                }
            })
        });
}

/// The rate of density change of the velocity field `v`,
/// `Dρ_i/Dt = v_i·S_i − m Σ_j v_j·∇W_ij − [Σ_b Ψ_b v_b·∇W_ib]` (2017, eq. 10), the bracket
/// with `bodies`: the velocity changes of a solve leave the bodies' own motion out. (The
/// solves compute it inside their own passes; this form serves the checks against brute
/// force.)
#[cfg(test)]
fn density_rate(s_lists: &Lists, v: &[Vector3<f32>], bodies: bool, rate: &mut [f32]) {
    rate.par_chunks_mut(CHUNK)
        .zip(s_lists.lists.par_iter())
        .enumerate()
        .for_each(|(chunk, (rate, list))| {
            for (k, r) in rate.iter_mut().enumerate() {
                *r = s_lists.rate_at(list, chunk * CHUNK + k, k, v, bodies);
            }
        });
}

/// CG's product `q = A d` from the velocity change `dv` of the pressures `d`,
/// `q_i = −(Dρ_i/Dt)(dv)/Δt` on the active set and 0 elsewhere, with `Σ_i d_i q_i`, in one
/// pass, added per fixed chunk in chunk order: the same total whatever the threads.
fn product(
    s_lists: &Lists,
    dv: &[Vector3<f32>],
    active: &[bool],
    d: &[f32],
    dt: f32,
    q: &mut [f32],
) -> f64 {
    let parts: Vec<f64> = q
        .par_chunks_mut(CHUNK)
        .zip(s_lists.lists.par_iter())
        .enumerate()
        .map(|(chunk, (q, list))| {
            let mut dq = 0.0_f64;
            for (k, q) in q.iter_mut().enumerate() {
                let i = chunk * CHUNK + k;
                *q = if active[i] {
                    -s_lists.rate_at(list, i, k, dv, false) / dt
                } else {
                    0.0
                };
                dq += (d[i] * *q) as f64;
            }
            dq
        })
        .collect();
    parts.into_iter().sum()
}

/// The velocity change of the pressures `k`, `Δv_i = −Δt (k_i S_i + m Σ_j k_j ∇W_ij)`
/// (2017, eq. 9 with Akinci's boundary term), written to `dv`.
fn pressure_velocity(s_lists: &Lists, kappa: &[f32], dt: f32, dv: &mut [Vector3<f32>]) {
    let Lists { p, geometry, lists } = s_lists;
    let m = p.mass;
    dv.par_chunks_mut(CHUNK)
        .zip(lists.par_iter())
        .enumerate()
        .for_each(|(chunk, (dv, list))| {
            for (k, d) in dv.iter_mut().enumerate() {
                let i = chunk * CHUNK + k;
                let (a, b) = (list.start[k] as usize, list.start[k + 1] as usize);
                // Two sets of sums, over even and odd entries, to halve the chains of
                // dependent additions; added in a fixed order.
                let mut acc = [[0.0_f32; 3]; 2];
                let (j, g) = (&list.j[a..b], &list.grad[a..b]);
                for (j, g) in j.chunks_exact(2).zip(g.chunks_exact(2)) {
                    for (acc, (&j, g)) in acc.iter_mut().zip(j.iter().zip(g)) {
                        let kj = kappa[j as usize];
                        acc[0] += kj * g[0];
                        acc[1] += kj * g[1];
                        acc[2] += kj * g[2];
                    }
                }
                if let (Some(&j), Some(g)) = (j.chunks_exact(2).remainder().first(), g.last()) {
                    let kj = kappa[j as usize];
                    acc[0][0] += kj * g[0];
                    acc[0][1] += kj * g[1];
                    acc[0][2] += kj * g[2];
                }
                let [e, o] = acc;
                let sum = Vector3::new(e[0] + o[0], e[1] + o[1], e[2] + o[2]);
                *d = -(geometry[i].grad_sum * kappa[i] + sum * m) * dt;
            }
        });
}

/// The fluid pairs' part of WCSPH's force pass ([`crate::wcsph::accelerations`]: the
/// pressure terms `p/ρ²`, here the warm start, and the viscosities), over the step's
/// neighbour lists instead of the grid, added to `acc`. The same pair term with the same
/// stored `∇W_ij`, so it stays antisymmetric; it visits the about 28 neighbours of a particle
/// instead of the about 160 candidates a lane pass packs, and needs no kernel evaluation.
/// The Newtonian viscosity is not here, whatever `p.nu`: DFSPH solves it implicitly after
/// this pass ([`viscosity_solve`]).
pub(crate) fn add_fluid_forces(
    p: &Params,
    s: &Scratch,
    x: &[Vector3<f32>],
    v: &[Vector3<f32>],
    density: &[f32],
    pressure_term: &[f32],
    acc: &mut [Vector3<f32>],
) {
    let (visc, eps) = (p.viscosity(), p.viscosity_softening());
    acc.par_chunks_mut(CHUNK)
        .zip(s.lists.par_iter())
        .enumerate()
        .for_each(|(chunk, (acc, list))| {
            for (k, out) in acc.iter_mut().enumerate() {
                let i = chunk * CHUNK + k;
                let (xi, vi, rho_i, pr_i) = (x[i], v[i], density[i], pressure_term[i]);
                let (a, b) = (list.start[k] as usize, list.start[k + 1] as usize);
                let mut f = [0.0_f32; 3];
                for (&j, g) in list.j[a..b].iter().zip(&list.grad[a..b]) {
                    let j = j as usize;
                    let d = xi - x[j];
                    let r2 = d.norm_squared();
                    let vx = (vi - v[j]).dot(&d);
                    // Only approaching pairs are damped: `min(v_ij·x_ij, 0)`.
                    let pi = -visc * vx.min(0.0) / ((rho_i + density[j]) * (r2 + eps));
                    let s = p.mass * (pr_i + pressure_term[j] + pi);
                    f[0] -= g[0] * s;
                    f[1] -= g[1] * s;
                    f[2] -= g[2] * s;
                }
                *out += Vector3::from(f);
            }
        });
}

/// The residual `‖b − A u‖`, relative to the larger of the velocity change `‖u − v*‖` found
/// so far and the flow's own variation `‖v* − v̄*‖` (its velocities less their mean), at
/// which the implicit viscosity solve stops (`viscosity_solve`). **\[choice\]** 10⁻²
/// (SPlisHSPlasH's default for this solver, there relative to `‖b‖`): the solution only sets
/// the velocities at which the viscous forces act, applied afterwards in the explicit form, so
/// what remains of the residual changes how implicit the step is, not the momentum it
/// conserves. At 10⁻³ the square duct of `tests/tests/duct_decay.rs` decayed the same to
/// three digits and the Taylor–Green cell of `viscous_decay.rs` at 1.06 instead of 1.07
/// times the exact rate, for 14 updates a step instead of 8.9 on a settling block at
/// `ν` = 0.05 m²/s (2026-12-17, each solve started from `u = v*`; started from the last
/// step's change, 10⁻² takes 4.3 updates and gives the Taylor–Green cell 1.06). Neither measure changes with a uniform drift of the fluid,
/// which `‖b‖` did (the review measured a 32% error in the change at 10 m/s with a
/// tolerance on `‖b‖`).
pub const VISCOSITY_TOLERANCE: f32 = 1e-2;

/// The most updates of one implicit viscosity solve. **\[choice\]** 1,000, apart from
/// [`crate::Dfsph::max_iterations`]: the updates grow with `√(νΔt)/d` (a block of 29,791
/// particles settling in a tank, `r` = 5 mm, took 4.3 a step at `ν` = 0.05 m²/s, and with
/// `ν_b = ν` 4.8, 39, 111 and 134 at 0.05, 1, 10 and 100 m²/s, means over its first 40
/// steps with the warm start, 2026-12-17), and a solve stopped short loses exact momentum conservation (a free
/// block at `ν` = 100 m²/s stopped at 20 updates lost 7.5·10⁻³ of its angular momentum in 20
/// steps, against 4.6·10⁻⁸ converged, measured by the review).
pub const VISCOSITY_MAX_ITERATIONS: u32 = 1000;

/// The largest `νΔt/d²` (with the larger of `ν` and `ν_b`, and the longest step DFSPH takes,
/// `dt_max` or the gravity bound) that a world accepts with DFSPH. **\[choice\]** 10⁵: a
/// column of water 0.4 m tall in a 0.6 m tank (`d` = 2.5 cm, 0.3 s, the gravity bound's
/// steps of 4.5 ms) stood with speeds of at most 5 mm/s up to `ν = ν_b` = 10⁴ m²/s
/// (`νΔt/d²` = 7.3·10⁴, at most 82 updates a solve), reached 3.4 m/s of spurious speed at
/// 10⁵ m²/s (7.3·10⁵), was compressed by 40%
/// in its third step at `ν` = 10⁶, and reached 427 m/s with `ν_b` = 10⁶ alone: single
/// precision's round-off in a system whose diagonal is 10⁵ times the identity's (measured
/// 2026-12-17).
pub const IMPLICIT_VISCOSITY_LIMIT: f32 = 1e5;

/// The fluid pairs' Newtonian term at particle `i` (the `k`-th of its chunk's `list`) for
/// the velocities `u`: `Σ_j c_ij ((u_i − u_j)·x_ij) ∇W_ij` with
/// `c_ij = 4(d+2)ν m/((ρ_i + ρ_j)(|x_ij|² + 0.01h²))`, the acceleration of
/// [`crate::wcsph`]'s notes over the stored `∇W_ij`; and its diagonal block
/// `Σ_j c_ij ∇W_ij x_ijᵀ` where `BLOCK`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn viscous_sum<const BLOCK: bool>(
    p: &Params,
    list: &ChunkList,
    i: usize,
    k: usize,
    x: &[Vector3<f32>],
    density: &[f32],
    u: &[Vector3<f32>],
    block: &mut Sym3,
) -> Vector3<f32> {
    let (a, b) = (list.start[k] as usize, list.start[k + 1] as usize);
    let (xi, ui, rho_i) = (x[i], u[i], density[i]);
    let (scale, eps) = (p.mass * p.newtonian(), p.viscosity_softening());
    let mut f = Vector3::zeros();
    for (&j, g) in list.j[a..b].iter().zip(&list.grad[a..b]) {
        let j = j as usize;
        let d = xi - x[j];
        let c = scale / ((rho_i + density[j]) * (d.norm_squared() + eps));
        let g = Vector3::from(*g);
        f += g * (c * (ui - u[j]).dot(&d));
        if BLOCK {
            block.add(&Sym3::outer(c, &g, &d), 1.0);
        }
    }
    f
}

/// The boundary's part of the implicit viscosity, for each fluid particle `i`:
/// `M_i = Σ_b c_ib ∇W_ib x_ibᵀ` and `q_i = Σ_b c_ib (g_b·x_ib) ∇W_ib` with
/// `c_ib = 2(d+2)ν_b Ψ_b/(ρ_i (|x_ib|² + 0.01h²))` and `g_b` the boundary particle's no-slip
/// velocity, so that the Newtonian boundary acceleration of
/// `wcsph::boundary_pair_acceleration` at velocity `v_i` is `M_i v_i − q_i`. Constant
/// through the solve: the no-slip velocities are the step's start's.
pub(crate) fn viscous_walls(
    p: &Params,
    nb: &Neighbourhood,
    x: &[Vector3<f32>],
    density: &[f32],
    s: &mut Scratch,
) {
    let (eps, scale) = (p.viscosity_softening(), p.newtonian_boundary());
    s.viscous
        .wall
        .par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(chunk, wall)| {
            let mut cells = nb.fluid.walk_cells();
            let mut cached: Option<(usize, [crate::CellBlock; 2])> = None;
            for (k, out) in wall.iter_mut().enumerate() {
                let i = chunk * CHUNK + k;
                let cell = cells.cell_of(i);
                let blocks = match cached {
                    Some((c, blocks)) if c == cell => blocks,
                    _ => {
                        let coord = nb.fluid.coord(cell);
                        let blocks = nb.boundary.each_ref().map(|l| l.grid.cells_around(coord));
                        cached = Some((cell, blocks));
                        blocks
                    }
                };
                let (xi, rho_i) = (x[i], density[i]);
                let (mut m, mut q) = (Sym3::default(), Vector3::zeros());
                for (layer, block) in nb.boundary.iter().zip(&blocks) {
                    layer.grid.for_each_point_in(block, |b| {
                        let d = xi - layer.x[b];
                        let r2 = d.norm_squared();
                        if r2 >= p.h2 {
                            return;
                        }
                        let psi = p.rest_density * layer.volume[b];
                        let c = psi * scale / (rho_i * (r2 + eps));
                        let g = d * p.kernel.grad_over_r(r2.sqrt());
                        m.add(&Sym3::outer(c, &g, &d), 1.0);
                        q += g * (c * layer.ghost[b].dot(&d));
                    });
                }
                *out = (m, q);
            }
        });
}

/// The Newtonian viscosity solved implicitly (Weiler, Koschier, Brand & Bender 2018, "A
/// physically consistent implicit viscosity solver for SPH fluids", whose Laplacian is this
/// crate's, [`crate::wcsph`]'s notes): the velocities `u` with `u = v* + Δt a(u)`, where `v*` are the
/// velocities `v` after the step's other forces and `a` the Newtonian acceleration, fluid
/// pairs and (with `walls`, from [`viscous_walls`]) boundary; backward Euler, stable at any
/// step. The system `(I − Δt ∂a/∂u) u = v* − Δt q` is symmetric positive definite (each
/// pair's block `c_ij ∇W_ij x_ijᵀ` is negative semi-definite and shared by `i` and `j`); it is
/// solved by conjugate gradients preconditioned with the inverse of each particle's 3 × 3
/// diagonal block (Weiler et al.'s choice), until
/// `‖b − A u‖ ≤` [`VISCOSITY_TOLERANCE`]`·max(‖u − v*‖, ‖v* − v̄*‖)` or after
/// `max_iterations` updates. It starts from the last solve's velocity change,
/// `u = v* + warm`, where `warm` holds one for every particle (as Weiler et al. and
/// SPlisHSPlasH do), and from `u = v*` otherwise; it leaves `warm = u − v*` for the next.
///
/// **\[choice\]** The forces are then applied in the explicit form at the solution,
/// `v = v* + Δt a(u)`, not as `v = u`: each pair's force stays equal, opposite and central
/// however far the solve went, so linear and angular momentum are conserved as in the
/// explicit term; with the solve converged the two are the same. A solve that stops at
/// `max_iterations` short of its tolerance leaves `v = u` instead: the explicit form would
/// add its whole residual. `solution` keeps `u`, at which the bodies feel the walls' viscous
/// reaction. Returns the number of updates.
#[allow(clippy::too_many_arguments)]
pub(crate) fn viscosity_solve(
    p: &Params,
    s: &mut Scratch,
    x: &[Vector3<f32>],
    density: &[f32],
    v: &mut [Vector3<f32>],
    walls: bool,
    dt: f32,
    max_iterations: u32,
) -> u32 {
    let Scratch { lists, viscous, .. } = s;
    let ViscousScratch {
        solution: u,
        residual,
        direction,
        product,
        inverse,
        wall,
        warm,
    } = viscous;
    let wall: &[(Sym3, Vector3<f32>)] = wall;
    let lists: &[ChunkList] = lists;
    let v_star: &[Vector3<f32>] = v;
    // The start u₀: v* + warm, or v*.
    let warm_start = warm.len() == v_star.len();
    if warm_start {
        u.par_iter_mut()
            .zip(v_star.par_iter().zip(warm.par_iter()))
            .with_min_len(MIN_CHUNK)
            .for_each(|(u, (v, w))| *u = v + w);
    } else {
        u.copy_from_slice(v_star);
    }
    // The diagonal blocks' inverses, r = b − A u₀, z = P⁻¹r, d = z; r·z, ‖r‖², ‖u₀ − v*‖².
    let start: &[Vector3<f32>] = u;
    let [mut rz, mut r2, v2, vx, vy, vz, mut change2] = fold_sums(
        residual
            .par_chunks_mut(CHUNK)
            .zip(direction.par_chunks_mut(CHUNK))
            .zip(inverse.par_chunks_mut(CHUNK))
            .zip(lists.par_iter())
            .enumerate()
            .map(|(chunk, (((r, d), inv), list))| {
                let (mut rz, mut r2, mut v2, mut change2) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
                let mut sum = Vector3::<f64>::zeros();
                for (k, ((r, d), inv)) in r.iter_mut().zip(d).zip(inv).enumerate() {
                    let i = chunk * CHUNK + k;
                    let mut block = Sym3::default();
                    let mut a = viscous_sum::<true>(p, list, i, k, x, density, start, &mut block);
                    let mut b = v_star[i];
                    if walls {
                        let (m, q) = &wall[i];
                        a += m.mul(&start[i]);
                        block.add(m, 1.0);
                        b -= q * dt;
                    }
                    // A = I − Δt ∂a/∂u.
                    let mut diagonal = Sym3::IDENTITY;
                    diagonal.add(&block, -dt);
                    *inv = diagonal.inverse();
                    // r = b − A u₀ = b − u₀ + Δt a(u₀).
                    *r = b - start[i] + a * dt;
                    *d = inv.mul(r);
                    rz += r.dot(d) as f64;
                    r2 += r.norm_squared() as f64;
                    v2 += v_star[i].norm_squared() as f64;
                    sum += v_star[i].cast::<f64>();
                    change2 += (start[i] - v_star[i]).norm_squared() as f64;
                }
                [rz, r2, v2, sum.x, sum.y, sum.z, change2]
            })
            .collect(),
    );
    // Converged when ‖r‖ ≤ tol·max(‖u − v*‖, ‖v* − v̄*‖), or at once where there is nothing
    // to solve: relative to the velocity change or to the flow's own variation, whichever
    // is larger, neither of which a uniform drift changes.
    let n = v_star.len().max(1) as f64;
    let variation2 = (v2 - (vx * vx + vy * vy + vz * vz) / n).max(0.0);
    let tol2 = (VISCOSITY_TOLERANCE as f64).powi(2);
    let converged = |r2: f64, change2: f64| r2 <= tol2 * f64::max(change2, variation2) || r2 == 0.0;
    let mut iterations = 0;
    while iterations < max_iterations && rz > 0.0 && !converged(r2, change2) {
        // q = A d, with d·q.
        let dir: &[Vector3<f32>] = direction;
        let [dq] = fold_sums(
            product
                .par_chunks_mut(CHUNK)
                .zip(lists.par_iter())
                .enumerate()
                .map(|(chunk, (q, list))| {
                    let mut dq = 0.0_f64;
                    let mut unused = Sym3::default();
                    for (k, q) in q.iter_mut().enumerate() {
                        let i = chunk * CHUNK + k;
                        let mut a =
                            viscous_sum::<false>(p, list, i, k, x, density, dir, &mut unused);
                        if walls {
                            a += wall[i].0.mul(&dir[i]);
                        }
                        *q = dir[i] - a * dt;
                        dq += dir[i].dot(q) as f64;
                    }
                    [dq]
                })
                .collect(),
        );
        if dq <= 0.0 {
            break;
        }
        let alpha = (rz / dq) as f32;
        let (q, inv) = (&*product, &*inverse);
        let [rz_next, r2_next, change2_next] = fold_sums(
            u.par_chunks_mut(CHUNK)
                .zip(residual.par_chunks_mut(CHUNK))
                .enumerate()
                .map(|(chunk, (u, r))| {
                    let (mut rz, mut r2, mut change2) = (0.0_f64, 0.0_f64, 0.0_f64);
                    for (k, (u, r)) in u.iter_mut().zip(r).enumerate() {
                        let i = chunk * CHUNK + k;
                        *u += dir[i] * alpha;
                        *r -= q[i] * alpha;
                        rz += r.dot(&inv[i].mul(r)) as f64;
                        r2 += r.norm_squared() as f64;
                        change2 += (*u - v_star[i]).norm_squared() as f64;
                    }
                    [rz, r2, change2]
                })
                .collect(),
        );
        iterations += 1;
        r2 = r2_next;
        change2 = change2_next;
        let beta = (rz_next / rz) as f32;
        rz = rz_next;
        let r: &[Vector3<f32>] = residual;
        direction
            .par_iter_mut()
            .enumerate()
            .with_min_len(MIN_CHUNK)
            .for_each(|(i, d)| *d = inverse[i].mul(&r[i]) + *d * beta);
    }
    let u: &[Vector3<f32>] = u;
    // The next solve's start.
    warm.resize(v_star.len(), Vector3::zeros());
    warm.par_iter_mut()
        .zip(u.par_iter().zip(v_star.par_iter()))
        .with_min_len(MIN_CHUNK)
        .for_each(|(w, (u, v))| *w = u - v);
    if !converged(r2, change2) {
        // Not converged: the explicit form at `u` would add the residual `r = v* + Δt a(u) − u`
        // to the velocities, unbounded at a step past the explicit term's stability; `u` is
        // CG's best approximation in the energy norm.
        v.par_iter_mut()
            .zip(u.par_iter())
            .with_min_len(MIN_CHUNK)
            .for_each(|(v, u)| *v = *u);
        return iterations;
    }
    // v = v* + Δt a(u).
    v.par_chunks_mut(CHUNK)
        .zip(lists.par_iter())
        .enumerate()
        .for_each(|(chunk, (v, list))| {
            let mut unused = Sym3::default();
            for (k, v) in v.iter_mut().enumerate() {
                let i = chunk * CHUNK + k;
                let mut a = viscous_sum::<false>(p, list, i, k, x, density, u, &mut unused);
                if walls {
                    let (m, q) = &wall[i];
                    a += m.mul(&u[i]) - q;
                }
                *v += a * dt;
            }
        });
    iterations
}

/// Per-chunk sums added in chunk order: the same whatever the threads.
fn fold_sums<const N: usize>(parts: Vec<[f64; N]>) -> [f64; N] {
    parts.into_iter().fold([0.0; N], |mut a, b| {
        for (a, b) in a.iter_mut().zip(b) {
            *a += b;
        }
        a
    })
}

/// What the gathers of a solve read: constant over the solves of a step.
struct Lists<'a> {
    p: &'a Params,
    geometry: &'a [Geometry],
    lists: &'a [ChunkList],
}

impl Lists<'_> {
    /// `Dρ_i/Dt` of `v` at particle `i`, the `k`-th of its chunk's `list`
    /// ([`density_rate`]).
    #[inline(always)]
    fn rate_at(
        &self,
        list: &ChunkList,
        i: usize,
        k: usize,
        v: &[Vector3<f32>],
        bodies: bool,
    ) -> f32 {
        let (a, b) = (list.start[k] as usize, list.start[k + 1] as usize);
        // Four sums, over the entries by their place modulo 4, to cut the chain of dependent
        // additions; added in a fixed order.
        let term = |j: u32, g: &[f32; 3]| {
            let vj = v[j as usize];
            vj.x * g[0] + vj.y * g[1] + vj.z * g[2]
        };
        let (j, g) = (&list.j[a..b], &list.grad[a..b]);
        let mut acc = [0.0_f32; 4];
        for (j, g) in j.chunks_exact(4).zip(g.chunks_exact(4)) {
            for (acc, (&j, g)) in acc.iter_mut().zip(j.iter().zip(g)) {
                *acc += term(j, g);
            }
        }
        let rest = j.len() / 4 * 4;
        for (acc, (&j, g)) in acc.iter_mut().zip(j[rest..].iter().zip(&g[rest..])) {
            *acc += term(j, g);
        }
        let acc = (acc[0] + acc[1]) + (acc[2] + acc[3]);
        let geo = &self.geometry[i];
        let flux = if bodies { geo.body_flux } else { 0.0 };
        v[i].dot(&geo.grad_sum) - self.p.mass * acc - flux
    }
}

/// Which constraint a solve enforces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Constraint {
    /// `Dρ_i/Dt = 0` on the interior particles (the velocity projection).
    Divergence,
    /// `(ρ*_i − ρ0)⁺ = 0` wherever the fluid would be compressed (the density solve).
    Density,
}

/// The fields a solve reads and changes.
pub(crate) struct Fields<'a> {
    pub density: &'a [f32],
    pub v: &'a mut [Vector3<f32>],
    /// Scratch for velocity changes.
    pub dv: &'a mut [Vector3<f32>],
}

/// One solve by projected, preconditioned conjugate gradients (see the module's notes):
/// corrects the pressure `total` (the world's, which holds the warm start the velocities
/// already carry) or, with `None`, the scratch's drift pressure from zero, by `x` solving
/// `A x = e/Δt²`, with `e = Δt·Dρ_i/Dt` for [`Constraint::Divergence`] and
/// `e = ρ_i − ρ0 + Δt·Dρ_i/Dt` for [`Constraint::Density`], over the active set, and applies
/// it to the velocities. Stops when `|e|/ρ0` (divergence) or `e⁺/ρ0` (density), summed over
/// the active set and divided by the fluid's particle count, is at most `tolerance` (and,
/// for the density, every particle's `e⁺/ρ0` at most [`WORST_DENSITY_ERROR`] or `tolerance`,
/// the looser), after at
/// least `min_iterations` updates. Returns the number of updates.
#[allow(clippy::too_many_arguments)]
pub(crate) fn solve(
    p: &Params,
    f: &mut Fields,
    total: Option<&mut [f32]>,
    s: &mut Scratch,
    constraint: Constraint,
    dt: f32,
    tolerance: f32,
    min_iterations: u32,
    max_iterations: u32,
) -> u32 {
    let n = f.v.len();
    let rho0 = p.rest_density;
    let scale = 1.0 / (n as f64 * rho0 as f64);
    let dt2 = dt * dt;
    let divergence = constraint == Constraint::Divergence;
    let Scratch {
        geometry,
        direction,
        product: product_q,
        residual,
        active,
        drift,
        lists,
        ..
    } = s;
    let pressure: &mut [f32] = match total {
        Some(total) => total,
        None => {
            drift.fill(0.0);
            drift
        }
    };
    let geometry: &[Geometry] = geometry;
    let ctx = Lists { p, geometry, lists };
    let error_of = |r: f32| {
        let e = r * dt2;
        if divergence { e.abs() } else { e.max(0.0) }
    };
    // The mean error within `tolerance` and, for the density, the largest within
    // `WORST_DENSITY_ERROR`, or `tolerance` where that is looser (the divergence's largest
    // error is not bounded).
    let converged = |err: f64, worst: f32| {
        err * scale <= tolerance as f64
            && (divergence || worst <= WORST_DENSITY_ERROR.max(tolerance) * rho0)
    };
    let mut iterations = 0;
    for round in 0..ROUNDS {
        // The right-hand side from the rate of density change of the velocities, the
        // active set and the first search direction z = r/D, with the error and `r·z`, in
        // one pass.
        let (v, density, pressure_now) = (&*f.v, f.density, &*pressure);
        let parts: Vec<(f64, f64, f32)> = residual
            .par_chunks_mut(CHUNK)
            .zip(active.par_chunks_mut(CHUNK))
            .zip(direction.par_chunks_mut(CHUNK))
            .zip(lists.par_iter())
            .enumerate()
            .map(|(chunk, (((r, active), d), list))| {
                let (mut err, mut rz, mut worst) = (0.0_f64, 0.0_f64, 0.0_f32);
                for (k, ((r, active), d)) in r.iter_mut().zip(active).zip(d).enumerate() {
                    let i = chunk * CHUNK + k;
                    let rate = ctx.rate_at(list, i, k, v, true);
                    let e = if divergence {
                        dt * rate
                    } else {
                        density[i] - rho0 + dt * rate
                    };
                    *active = match (divergence, round) {
                        (true, 0) => geometry[i].interior,
                        (true, _) => *active,
                        (false, 0) => e > 0.0 || pressure_now[i] > 0.0,
                        (false, _) => *active || e > 0.0,
                    };
                    *r = if *active { e / dt2 } else { 0.0 };
                    *d = *r * geometry[i].factor;
                    err += error_of(*r) as f64;
                    worst = worst.max(error_of(*r));
                    rz += (*r * *r * geometry[i].factor) as f64;
                }
                (err, rz, worst)
            })
            .collect();
        let (err, mut rz, worst) = parts
            .into_iter()
            .fold((0.0, 0.0, 0.0_f32), |(e, z, w), (pe, pz, pw)| {
                (e + pe, z + pz, w.max(pw))
            });
        if (converged(err, worst) && iterations >= min_iterations)
            || (round > 0 && iterations >= max_iterations)
        {
            break;
        }
        while iterations < max_iterations && rz > 0.0 {
            // q = A d: the velocity change of the pressures d, then its density change.
            pressure_velocity(&ctx, direction, dt, f.dv);
            let dq = product(&ctx, f.dv, active, direction, dt, product_q);
            if dq <= 0.0 {
                break;
            }
            let alpha = (rz / dq) as f32;
            // The update, with the error and `r·z` of the new residual in the same pass.
            let (d, q, factor) = (&*direction, &*product_q, geometry);
            let parts: Vec<(f64, f64, f32)> =
                f.v.par_chunks_mut(CHUNK)
                    .zip(pressure.par_chunks_mut(CHUNK))
                    .zip(residual.par_chunks_mut(CHUNK))
                    .enumerate()
                    .map(|(chunk, ((v, k), r))| {
                        let (mut err, mut rz, mut worst) = (0.0_f64, 0.0_f64, 0.0_f32);
                        for (o, ((v, k), r)) in v.iter_mut().zip(k).zip(r).enumerate() {
                            let i = chunk * CHUNK + o;
                            *v += f.dv[i] * alpha;
                            *k += alpha * d[i];
                            *r -= alpha * q[i];
                            err += error_of(*r) as f64;
                            worst = worst.max(error_of(*r));
                            rz += (*r * *r * factor[i].factor) as f64;
                        }
                        (err, rz, worst)
                    })
                    .collect();
            let (err, rz_next, worst) = parts
                .into_iter()
                .fold((0.0, 0.0, 0.0_f32), |(e, z, w), (pe, pz, pw)| {
                    (e + pe, z + pz, w.max(pw))
                });
            iterations += 1;
            if (converged(err, worst) && iterations >= min_iterations)
                || iterations >= max_iterations
            {
                break;
            }
            let r = &*residual;
            let beta = (rz_next / rz) as f32;
            rz = rz_next;
            direction
                .par_iter_mut()
                .enumerate()
                .with_min_len(MIN_CHUNK)
                .for_each(|(i, d)| *d = r[i] * geometry[i].factor + beta * *d);
        }
        // No tension: the particles left with a negative pressure leave the active set at
        // pressure 0, and what their negative part did to the velocities is taken back.
        if !pressure.par_iter().any(|&k| k < 0.0) {
            break;
        }
        direction
            .par_iter_mut()
            .zip(pressure.par_iter_mut())
            .zip(active.par_iter_mut())
            .with_min_len(MIN_CHUNK)
            .for_each(|((d, k), active)| {
                *d = (-*k).max(0.0);
                if *k < 0.0 {
                    *k = 0.0;
                    *active = false;
                }
            });
        pressure_velocity(&ctx, direction, dt, f.dv);
        f.v.par_iter_mut()
            .zip(f.dv.par_iter())
            .with_min_len(MIN_CHUNK)
            .for_each(|(v, dv)| *v += dv);
        if iterations >= max_iterations {
            break;
        }
    }
    iterations
}

#[cfg(test)]
pub(crate) mod for_tests {
    //! The gathers on their own, for the checks against brute force in `world.rs`.
    use super::*;

    pub fn density_rate(p: &Params, s: &Scratch, v: &[Vector3<f32>], rate: &mut [f32]) {
        let ctx = Lists {
            p,
            geometry: &s.geometry,
            lists: &s.lists,
        };
        super::density_rate(&ctx, v, true, rate)
    }

    pub fn pressure_velocity(
        p: &Params,
        s: &Scratch,
        kappa: &[f32],
        dt: f32,
        dv: &mut [Vector3<f32>],
    ) {
        let ctx = Lists {
            p,
            geometry: &s.geometry,
            lists: &s.lists,
        };
        super::pressure_velocity(&ctx, kappa, dt, dv)
    }
}
