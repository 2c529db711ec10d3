//! The fluid world's configuration, and its validation.

use crate::ConfigError;
use serde::{Deserialize, Serialize};

/// The smallest support radius, in particle radii (**\[choice\]**): the kernel sum over the
/// starting lattice (spacing `2r`) is then within 0.5% of `ρ0` (1.0045 at 3.5 `r`, exactly 1
/// at the default 4 `r`). Below it the fluid starts compressed, by 9% at 3 `r`, 19% at
/// 2.8 `r` and 155% at 2 `r`, where every world failed its first step.
pub const MIN_SUPPORT: f32 = 3.5;

/// The largest support radius, in particle radii (**\[choice\]**): 10 `r` is five particle
/// spacings, about 520 neighbours a particle against 33 at the default 4 `r`; beyond it a
/// step sums over thousands of neighbours, and finding the walls' rest distance alone takes
/// minutes.
pub const MAX_SUPPORT: f32 = 10.0;

/// Whether the support radius `h` lies within [`MIN_SUPPORT`] to [`MAX_SUPPORT`] particle
/// radii `r`, with a relative slack of 10⁻⁶ for the rounding of a bound given as a multiple
/// of `r` (0.125 is 10 × 0.0125, though not in `f32`). False for a NaN.
pub fn support_in_bounds(h: f32, r: f32) -> bool {
    h >= MIN_SUPPORT * r * (1.0 - 1e-6) && h <= MAX_SUPPORT * r * (1.0 + 1e-6)
}

/// The largest artificial viscosity `α`, `α_b` (**\[choice\]**): the term's viscosity is
/// about `α·h·c/10` (`crate::wcsph`'s factors), so at 10³ the Reynolds number of a flow at the
/// speed of sound over one support radius is 10⁻², far past any fluid the term stands for
/// (0.01–1 is usual); values near 10³⁸ overflowed in the first step. A viscous fluid takes
/// [`Config::kinematic_viscosity`], in physical units.
pub const MAX_ARTIFICIAL_VISCOSITY: f32 = 1000.0;

/// An axis-aligned box, `min` to `max`, in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    /// The lower corner.
    pub min: [f32; 3],
    /// The upper corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// The box from `min` to `max`.
    pub fn new(min: [f32; 3], max: [f32; 3]) -> Self {
        Self { min, max }
    }

    /// Whether `other` lies inside this box (faces may touch).
    pub fn contains(&self, other: &Aabb) -> bool {
        (0..3).all(|a| other.min[a] >= self.min[a] && other.max[a] <= self.max[a])
    }
}

/// The pressure solver of a [`Config`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Solver {
    /// Weakly compressible SPH (Becker & Teschner 2007), the paper's solver: pressure from the
    /// Tait equation of state, an explicit step bounded by the speed of sound.
    #[default]
    Wcsph,
    /// Divergence-free SPH (Bender & Koschier 2015, 2017) in the split form of
    /// [`crate::dfsph`]: pressure is solved for, so the step is bounded by the
    /// flow's speed and by gravity, not by the speed of sound.
    Dfsph(Dfsph),
}

/// The tolerances of the DFSPH solver ([`Solver::Dfsph`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Dfsph {
    /// The velocity projection stops when the density change its velocities would make in
    /// a step, `|Dρ/Dt|·Δt/ρ0` summed over the particles it acts on, is at most this times the
    /// fluid's particle count.
    /// Default 10⁻⁴ (measured: 10⁻³ lets the hydrostatic column drift).
    pub velocity_tolerance: f32,
    /// The constant-density solve stops when the average compression predicted at the
    /// step's end, `(ρ* − ρ0)⁺/ρ0` over the fluid, is at most this, and no particle's is
    /// above 1% ([`crate::dfsph::WORST_DENSITY_ERROR`]) or this, if larger. Default 10⁻⁴.
    pub density_tolerance: f32,
    /// Most conjugate-gradient updates of each pressure solve per step; a step that reaches it
    /// goes on with the pressure it has (its [`crate::StepInfo`] shows the counts). Default
    /// 100. The implicit viscosity has its own cap, [`crate::dfsph::VISCOSITY_MAX_ITERATIONS`].
    pub max_iterations: u32,
}

impl Default for Dfsph {
    fn default() -> Self {
        Self {
            velocity_tolerance: 1e-4,
            density_tolerance: 1e-4,
            max_iterations: 100,
        }
    }
}

/// Everything the fluid solver needs to know, in SI units. Build it with
/// [`Config::new`] and adjust the public fields; [`crate::World::new`] validates it.
///
/// Defaults follow `scheme.md` §1: `h = 4r`, `ρ0 = 1000 kg/m³`, `γ = 7`, a speed of sound of
/// ten times the largest expected speed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Fluid particle radius `r` (m); particles are spaced `d = 2r`.
    pub particle_radius: f32,
    /// Kernel support radius `h` (m), from [`MIN_SUPPORT`] to [`MAX_SUPPORT`] particle radii;
    /// `None` means `4r` (scheme.md §1 **\[choice\]**).
    pub support_radius: Option<f32>,
    /// Rest density `ρ0` (kg/m³).
    pub rest_density: f32,
    /// Gravity (m/s²); `y` is up.
    pub gravity: [f32; 3],
    /// Monaghan artificial viscosity `α` between fluid particles (Becker & Teschner 2007,
    /// eq. 11). Dimensionless; 0 disables it. It damps approaching pairs only, with a strength
    /// set by `h` and the speed of sound; for a viscosity given in physical units use
    /// [`Config::kinematic_viscosity`].
    pub viscosity: f32,
    /// Newtonian kinematic viscosity `ν` (m²/s) between fluid particles, added to the
    /// artificial term; default 0. The SPH Laplacian of Monaghan (2005) on every pair, in the
    /// form of the artificial term, so it conserves linear and angular momentum exactly
    /// ([`crate::wcsph`] gives the formula and why this form). It acts between fluid
    /// particles only; walls and bodies take theirs from
    /// [`Config::boundary_kinematic_viscosity`] (for a fluid that sticks to them, set it to
    /// `ν` too) and from [`Config::boundary_viscosity`]. Values of 10⁻³–10⁻¹ give oil- to
    /// honey-like fluids; water's 10⁻⁶ m²/s decays a flow far more slowly than SPH's own
    /// numerical losses do, though even it changes a small sloshing wave's period (the
    /// README's validation table).
    ///
    /// WCSPH applies the term explicitly, so its step obeys the stability bound
    /// `Δt ≤ 0.05·d²/ν` ([`crate::VISCOUS_STEP`]): large values cost steps (0.05 ms at `d` =
    /// 1 cm and `ν` = 0.1 m²/s), and a `ν` whose bound falls below `dt_min` is refused. DFSPH
    /// solves it implicitly (Weiler et al. 2018, [`crate::dfsph`]), at any step: use DFSPH for
    /// very viscous fluids. Its backward Euler decays a flow whose viscous time `L²/ν` is
    /// shorter than the step more slowly than the exact flow would (a mode of rate `λ` by
    /// `1/(1 + λΔt)` a step instead of `exp(−λΔt)`).
    ///
    /// How exact it is: against the exact Laplacian of divergence-free fields on a cubic
    /// lattice it gives 0.70 (shear along an axis) to 1.43 times (shear along a diagonal,
    /// a Taylor–Green cell) at `h = 4r`, an anisotropy of the kernel's fourth moment at two
    /// spacings of support that disordered particles average out only in part (0.79–1.01 with
    /// the lattice jittered by ±0.3 spacings). The README's validation section has the
    /// measured decay of a Taylor–Green cell.
    #[serde(default)]
    pub kinematic_viscosity: f32,
    /// Newtonian kinematic viscosity `ν_b` (m²/s) between fluid and boundary particles, walls
    /// and bodies alike; default 0. The same Laplacian as [`Config::kinematic_viscosity`]'s,
    /// with each boundary particle standing for the fluid it displaces (its `Ψ_b = ρ0·V_b`
    /// for `m_j`, the fluid particle's own density for `ρ_j`, the wall's or body's velocity
    /// for `v_j`): a no-slip wall whose shear follows `ν_b`. A body feels the opposite
    /// force. Set it to `ν` for a fluid that sticks to what it touches, and leave it at 0 for
    /// walls the fluid slides along; [`Config::boundary_viscosity`]'s artificial term is
    /// added to it, so set that to 0 for a wall whose friction is `ν_b`'s alone. How exact
    /// it is (the square duct of `tests/tests/duct_decay.rs`) is in the README's validation
    /// table ([`crate::wcsph`] gives the formula). WCSPH's step obeys the same bound as `ν`'s,
    /// with the larger of the two; DFSPH solves both implicitly.
    #[serde(default)]
    pub boundary_kinematic_viscosity: f32,
    /// Artificial viscosity `α_b` between fluid and the static boundary particles, the
    /// domain's walls and fixed bodies (Akinci et al. 2012, eq. 12): 0 gives free-slip walls,
    /// larger values wall friction. The default, 0.5, acts as a no-slip wall: with it the
    /// collapse of a water column follows Martin & Moyce's measured surge front within 9%
    /// (8.8% at worst with WCSPH; the test's bound is 10%), while free-slip walls let it run
    /// 10–19% ahead (`tests/tests/martin_moyce.rs`). Movable bodies take theirs from
    /// [`Config::body_viscosity`].
    pub boundary_viscosity: f32,
    /// Artificial viscosity `α_b` between fluid and movable bodies, in the form of
    /// [`Config::boundary_viscosity`]; default 0 (**\[choice\]**: scheme.md §1 couples bodies by
    /// pressure alone). The term's viscosity `α_b·h·c/(2ρ)` is set by the speed of sound, not
    /// by the fluid: at 0.5 it holds a layer of water on whatever a body brings up from under
    /// the surface, and the body floats that much deeper. A 500 kg/m³ box released on a
    /// pool's floor rose in 0.5 s and floated 0.496 submerged at 0, against 1.1 s and 0.594
    /// at 0.5 (`tests/tests/buoyancy.rs`, WCSPH, 2026-12-18); a cylinder dropped into
    /// scene 3's pool at 4 particle spacings across came up awash at 0.5. A Newtonian
    /// friction in physical units is [`Config::boundary_kinematic_viscosity`]'s, for walls
    /// and bodies alike.
    #[serde(default)]
    pub body_viscosity: f32,
    /// Speed of sound `c` (m/s) in the Tait equation of state. `None` picks
    /// `c = 10 · max(√(2|g|H), |v₀|max)` where `H` is the height of the highest fluid particle
    /// above the domain's lowest point (along `g`) and `|v₀|max` the largest initial speed —
    /// ten times the fastest a particle can fall, which keeps density errors near 1%
    /// (scheme.md §1, eq. 3). DFSPH has no equation of state and does not step by it, but
    /// its artificial viscosities (`viscosity`, `boundary_viscosity`, `body_viscosity`) are
    /// scaled by it, so the same `c` gives both solvers the same friction.
    pub speed_of_sound: Option<f32>,
    /// CFL number `λ` of the adaptive step (Ihmsen et al. 2010):
    /// `Δt = min(λ·d/(c + v_max), λ_a·√(d/a_max))` with `λ_a = λ/2`, `d = 2r`.
    pub cfl: f32,
    /// Smallest time step (s); default 10⁻⁶ s. The CFL step is never taken shorter, even
    /// where the condition asks for less (only the cut onto an output frame can shorten a
    /// step further), so a `dt_min` above it lets the fluid blow up; `dt_min = dt_max` fixes
    /// the step at that value whatever the CFL condition says. An
    /// engine with a fixed tick sets `frame_interval` to it and calls
    /// [`World::advance_frame`](crate::World::advance_frame) instead, which takes the stable
    /// steps that end exactly on the tick.
    pub dt_min: f32,
    /// Largest time step (s). Default 0.02 s: WCSPH's acoustic condition keeps its steps far
    /// below it; DFSPH's steps are set by the flow and by its own bound `0.09·√(d/|g|)`
    /// ([`crate::dfsph`]), which is 20 ms at scene 2's paper size (`d` = 0.5 m).
    pub dt_max: f32,
    /// Output frame interval (s): steps are cut so that one ends exactly on every multiple of
    /// it. `None`: steps are never cut.
    pub frame_interval: Option<f64>,
    /// The simulation domain. With `walls` it is a closed tank; in any case a fluid
    /// particle that leaves it stops the run with [`crate::StepError::LeftDomain`].
    pub domain: Aabb,
    /// Sample the domain's six faces into boundary particles.
    pub walls: bool,
    /// Blocks filled with fluid particles on a cubic lattice of spacing `d`, the first layer
    /// `r` inside each face.
    pub fluid: Vec<Aabb>,
    /// Re-sort the particle arrays along the Z-order curve every this many steps (≥ 1).
    /// Default 1: the density and force passes pack each cell's neighbour candidates once
    /// and reuse them for all of the cell's particles, which needs those particles adjacent
    /// in the arrays; with sorting every step they always are, and the sort itself costs
    /// less than the repacking a stale order causes (README, performance table).
    pub sort_interval: u32,
    /// Largest allowed density error `(ρ − ρ0)/ρ0` of any particle (a fraction); past it a step
    /// fails with [`crate::StepError::DensityError`]. Default 0.3: where water hits a wall at
    /// speed `v` it is compressed by the water-hammer pressure `ρ0·c·v`, a density error of
    /// `v/c` ≈ 10% with the default speed of sound; three times that means the model has
    /// broken down (too large a step, too small a `c`).
    pub max_density_error: f32,
    /// The pressure solver. Default WCSPH, the paper's (also for states saved before there
    /// was a choice).
    #[serde(default)]
    pub solver: Solver,
}

impl Config {
    /// A water configuration with particle radius `r` in `domain`, walls on, no fluid yet.
    pub fn new(particle_radius: f32, domain: Aabb) -> Self {
        Self {
            particle_radius,
            support_radius: None,
            rest_density: 1000.0,
            gravity: [0.0, -9.81, 0.0],
            viscosity: 0.02,
            kinematic_viscosity: 0.0,
            boundary_kinematic_viscosity: 0.0,
            boundary_viscosity: 0.5,
            body_viscosity: 0.0,
            speed_of_sound: None,
            cfl: 0.4,
            dt_min: 1e-6,
            dt_max: 0.02,
            frame_interval: None,
            domain,
            walls: true,
            fluid: Vec::new(),
            sort_interval: 1,
            max_density_error: 0.3,
            solver: Solver::Wcsph,
        }
    }

    /// The explicit Newtonian viscosity's bound on the step, `VISCOUS_STEP·d²/ν` with
    /// `d = 2r` and the larger of `ν` and `ν_b` ([`crate::VISCOUS_STEP`]); `None` without
    /// either. WCSPH's steps obey it; DFSPH, which solves the viscosity implicitly, does not.
    pub fn viscous_step_bound(&self) -> Option<f32> {
        let nu = self
            .kinematic_viscosity
            .max(self.boundary_kinematic_viscosity);
        let d = 2.0 * self.particle_radius;
        (nu > 0.0).then(|| crate::VISCOUS_STEP * d * d / nu)
    }

    /// The name and value of the larger Newtonian viscosity, `ν` or `ν_b`: the one that sets
    /// [`Config::viscous_step_bound`].
    pub fn binding_viscosity(&self) -> (&'static str, f32) {
        if self.boundary_kinematic_viscosity > self.kinematic_viscosity {
            (
                "boundary_kinematic_viscosity",
                self.boundary_kinematic_viscosity,
            )
        } else {
            ("kinematic_viscosity", self.kinematic_viscosity)
        }
    }

    /// The support radius in force: the configured one or `4r`.
    pub fn support(&self) -> f32 {
        self.support_radius.unwrap_or(4.0 * self.particle_radius)
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |field: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::new(
                    field,
                    format!("must be positive and finite, got {v}"),
                ))
            }
        };
        let finite3 = |field: &str, v: &[f32; 3]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(ConfigError::new(
                    field,
                    format!("must be finite, got {v:?}"),
                ))
            }
        };
        let non_negative = |field: &str, v: f32| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(ConfigError::new(
                    field,
                    format!("must be ≥ 0 and finite, got {v}"),
                ))
            }
        };
        positive("particle_radius", self.particle_radius)?;
        if let Some(h) = self.support_radius {
            positive("support_radius", h)?;
            let (lo, hi) = (
                MIN_SUPPORT * self.particle_radius,
                MAX_SUPPORT * self.particle_radius,
            );
            if !support_in_bounds(h, self.particle_radius) {
                return Err(ConfigError::new(
                    "support_radius",
                    format!(
                        "must lie between {MIN_SUPPORT}·particle_radius = {lo} and \
                         {MAX_SUPPORT}·particle_radius = {hi}, got {h}"
                    ),
                ));
            }
        }
        positive("rest_density", self.rest_density)?;
        finite3("gravity", &self.gravity)?;
        let g2: f32 = self.gravity.iter().map(|g| g * g).sum();
        if !g2.is_finite() {
            return Err(ConfigError::new(
                "gravity",
                format!(
                    "its magnitude is out of single precision's range, got {:?}",
                    self.gravity
                ),
            ));
        }
        for (field, alpha) in [
            ("viscosity", self.viscosity),
            ("boundary_viscosity", self.boundary_viscosity),
            ("body_viscosity", self.body_viscosity),
        ] {
            non_negative(field, alpha)?;
            if alpha > MAX_ARTIFICIAL_VISCOSITY {
                return Err(ConfigError::new(
                    field,
                    format!(
                        "{alpha} is past the largest artificial viscosity, \
                         {MAX_ARTIFICIAL_VISCOSITY}; for a viscous fluid set \
                         kinematic_viscosity"
                    ),
                ));
            }
        }
        non_negative("kinematic_viscosity", self.kinematic_viscosity)?;
        non_negative(
            "boundary_kinematic_viscosity",
            self.boundary_kinematic_viscosity,
        )?;
        if let Some(c) = self.speed_of_sound {
            positive("speed_of_sound", c)?;
        }
        positive("cfl", self.cfl)?;
        positive("dt_min", self.dt_min)?;
        positive("dt_max", self.dt_max)?;
        if self.dt_min > self.dt_max {
            return Err(ConfigError::new(
                "dt_min",
                format!(
                    "the step's upper bound, {} s, is below its lower bound, {} s",
                    self.dt_max, self.dt_min
                ),
            ));
        }
        if let Some(f) = self.frame_interval
            && !(f.is_finite() && f > 0.0)
        {
            return Err(ConfigError::new(
                "frame_interval",
                format!("must be positive and finite, got {f}"),
            ));
        }
        finite3("domain.min", &self.domain.min)?;
        finite3("domain.max", &self.domain.max)?;
        for a in 0..3 {
            let extent = self.domain.max[a] - self.domain.min[a];
            if !extent.is_finite() {
                return Err(ConfigError::new(
                    "domain.max",
                    format!(
                        "the domain's extent on axis {a} ({} to {}) overflows an f32",
                        self.domain.min[a], self.domain.max[a]
                    ),
                ));
            }
            if extent < 2.0 * self.particle_radius {
                return Err(ConfigError::new(
                    "domain.max",
                    format!(
                        "domain must be at least one particle diameter wide on every axis \
                         (axis {a}: {} to {})",
                        self.domain.min[a], self.domain.max[a]
                    ),
                ));
            }
        }
        for (k, block) in self.fluid.iter().enumerate() {
            finite3(&format!("fluid[{k}].min"), &block.min)?;
            finite3(&format!("fluid[{k}].max"), &block.max)?;
            if (0..3).any(|a| block.max[a] <= block.min[a]) {
                return Err(ConfigError::new(
                    format!("fluid[{k}].max"),
                    format!("must exceed fluid[{k}].min on every axis"),
                ));
            }
            if let Some(j) = self.fluid[..k]
                .iter()
                .position(|b| (0..3).all(|a| block.min[a] < b.max[a] && b.min[a] < block.max[a]))
            {
                return Err(ConfigError::new(
                    format!("fluid[{k}]"),
                    format!("overlaps fluid[{j}]: their particles would coincide"),
                ));
            }
            if !self.domain.contains(block) {
                return Err(ConfigError::new(
                    format!("fluid[{k}]"),
                    format!(
                        "block {:?}–{:?} is not inside the domain {:?}–{:?}",
                        block.min, block.max, self.domain.min, self.domain.max
                    ),
                ));
            }
        }
        if self.sort_interval == 0 {
            return Err(ConfigError::new("sort_interval", "must be at least 1"));
        }
        positive("max_density_error", self.max_density_error)?;
        if let Solver::Dfsph(d) = &self.solver {
            positive("solver.velocity_tolerance", d.velocity_tolerance)?;
            positive("solver.density_tolerance", d.density_tolerance)?;
            if d.max_iterations == 0 {
                return Err(ConfigError::new(
                    "solver.max_iterations",
                    "must be at least 1",
                ));
            }
        }
        Ok(())
    }
}
