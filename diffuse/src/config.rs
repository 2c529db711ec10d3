//! Parameters of the diffuse pass (scheme.md §§2–4, the paper's Tables 1–3).

use serde::{Deserialize, Serialize};

/// How diffuse particles are generated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// The paper's rule: velocity difference with the approach weight times kinetic energy
    /// (eqs. 9–16).
    Entropy,
    /// The baseline of Ihmsen et al. 2012: wave-crest potential times kinetic energy
    /// (the paper's Figure 10, lower row).
    WaveCrest,
    /// No generation.
    None,
}

/// A clamp map's thresholds `(min, max)` (eq. 14).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// Below or at `min` the map is 0.
    pub min: f32,
    /// Above `max` the map is 1.
    pub max: f32,
}

/// The coupling constants of one kind of diffuse particle (eq. 24, eq. 29).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindParams {
    /// Weight of gravity, `k_ext` (fixed by eqs. 26–28: 1 for spray and bubbles, 0 for foam).
    pub k_ext: f32,
    /// Buoyancy, `k_b` (bubbles only; 0 for spray and foam, eqs. 26–27).
    pub k_b: f32,
    /// Drag towards the fluid's velocity, `k_cp`, a per-step relaxation (0 for spray, eq. 26).
    pub k_cp: f32,
    /// Lifetime decay rate, `k_t` (eq. 29).
    pub k_t: f32,
}

/// The largest `k_max` (1/s): 500 times the paper's largest (200, scene 1). **\[choice\]** A
/// bound, because each emitter draws up to `k_max·Δt` particles a step whatever the cap:
/// `10³⁰` once made a step run for good, out of reach of Ctrl-C.
pub const MAX_SAMPLING_FREQUENCY: f32 = 1.0e5;

/// The largest emission range `K_h`, `K_r`: 50 times the paper's largest (20, scene 2).
/// **\[choice\]** A bound, because the paths of particles placed that far are checked against
/// the bodies cell by cell: `10³⁰` once made a step run for good.
pub const MAX_EMISSION_RANGE: f32 = 1000.0;

/// Everything the diffuse pass needs besides the fluid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiffuseConfig {
    /// The generation rule.
    pub rule: Rule,
    /// `φv_min, φv_max`: thresholds of the velocity difference (eq. 15).
    pub velocity_difference: Range,
    /// `φE_min, φE_max`: thresholds of the kinetic energy per unit mass, J/kg (eq. 15,
    /// scheme.md §2 **\[choice\]**).
    pub kinetic_energy: Range,
    /// Thresholds of the wave-crest potential for [`Rule::WaveCrest`] (Ihmsen et al. 2012
    /// use 2 and 8).
    pub wave_crest: Range,
    /// `k_max`, the "sampling frequency" (1/s): at most `k_max·Δt` particles per emitter per
    /// step (eq. 16).
    pub k_max: f32,
    /// Most live diffuse particles; no more are emitted once it is reached.
    pub cap: usize,
    /// `t_max` (s): lifetimes are drawn uniformly in `(0, t_max]`.
    pub lifetime: f32,
    /// `K_h`, `K_r`: the emission cylinder's height and radius scale (eqs. 17–19).
    pub emission_range: [f32; 2],
    /// Spray: `k_ext = 1, k_b = 0, k_cp = 0` (eq. 26).
    pub spray: KindParams,
    /// Foam: `k_ext = 0, k_b = 0` (eq. 27).
    pub foam: KindParams,
    /// Bubbles: `k_ext = 1` (eq. 28).
    pub bubble: KindParams,
    /// Fewer fluid neighbours than `neighbours[0]`: spray; more than `neighbours[1]`:
    /// bubble; otherwise foam (scheme.md §3: 6 and 20). The fluid the walls mirror counts
    /// ([`crate::FluidState::walls`]).
    pub neighbours: [u32; 2],
    /// With `false`, every diffuse particle is advected as spray (the paper's Figure 11,
    /// left).
    pub coupling: bool,
    /// Seed of the counter-based random numbers.
    pub seed: u64,
    /// Also time a two-way cross neighbour search between fluid and diffuse particles each
    /// step (the paper's Figure 16 baseline). It changes nothing.
    pub time_two_way: bool,
}

impl Default for DiffuseConfig {
    /// The paper's scene 2 (Table 2): φv 1.5–5, φE 2–7, `k_max` 30, cap 6.5·10⁵,
    /// `k_b` 5.6, `k_cp` 0.5, `k_t` 0.5 / 1.0 / 0.33, `t_max` 3 s; emission range 1.
    fn default() -> Self {
        Self {
            rule: Rule::Entropy,
            velocity_difference: Range { min: 1.5, max: 5.0 },
            kinetic_energy: Range { min: 2.0, max: 7.0 },
            wave_crest: Range { min: 2.0, max: 8.0 },
            k_max: 30.0,
            cap: 650_000,
            lifetime: 3.0,
            emission_range: [1.0, 1.0],
            spray: KindParams {
                k_ext: 1.0,
                k_b: 0.0,
                k_cp: 0.0,
                k_t: 0.5,
            },
            foam: KindParams {
                k_ext: 0.0,
                k_b: 0.0,
                k_cp: 0.5,
                k_t: 1.0,
            },
            bubble: KindParams {
                k_ext: 1.0,
                k_b: 5.6,
                k_cp: 0.5,
                k_t: 0.33,
            },
            neighbours: [6, 20],
            coupling: true,
            seed: 0,
            time_two_way: false,
        }
    }
}

/// A diffuse parameter that cannot be used; `field` names it as in [`DiffuseConfig`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid `diffuse.{field}`: {reason}")]
pub struct DiffuseConfigError {
    /// The offending field.
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl DiffuseConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), DiffuseConfigError> {
        let err = |field: &str, reason: String| {
            Err(DiffuseConfigError {
                field: field.into(),
                reason,
            })
        };
        let finite_non_negative = |field: &str, v: f32| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                err(field, format!("must be ≥ 0 and finite, got {v}"))
            }
        };
        for (name, r) in [
            ("velocity_difference", self.velocity_difference),
            ("kinetic_energy", self.kinetic_energy),
            ("wave_crest", self.wave_crest),
        ] {
            finite_non_negative(&format!("{name}.min"), r.min)?;
            finite_non_negative(&format!("{name}.max"), r.max)?;
            if r.max <= r.min {
                return err(
                    &format!("{name}.max"),
                    format!("must exceed {name}.min = {}, got {}", r.min, r.max),
                );
            }
        }
        finite_non_negative("k_max", self.k_max)?;
        if self.k_max > MAX_SAMPLING_FREQUENCY {
            return err(
                "k_max",
                format!(
                    "must be at most {MAX_SAMPLING_FREQUENCY} /s, got {}",
                    self.k_max
                ),
            );
        }
        if !(self.lifetime.is_finite() && self.lifetime > 0.0) {
            return err(
                "lifetime",
                format!("must be positive, got {}", self.lifetime),
            );
        }
        for (k, v) in self.emission_range.iter().enumerate() {
            finite_non_negative(&format!("emission_range[{k}]"), *v)?;
            if *v > MAX_EMISSION_RANGE {
                return err(
                    &format!("emission_range[{k}]"),
                    format!("must be at most {MAX_EMISSION_RANGE}, got {v}"),
                );
            }
        }
        for (name, p) in [
            ("spray", self.spray),
            ("foam", self.foam),
            ("bubble", self.bubble),
        ] {
            for (f, v) in [("k_ext", p.k_ext), ("k_cp", p.k_cp), ("k_t", p.k_t)] {
                finite_non_negative(&format!("{name}.{f}"), v)?;
            }
            if !p.k_b.is_finite() {
                return err(
                    &format!("{name}.k_b"),
                    format!("must be finite, got {}", p.k_b),
                );
            }
            if p.k_cp > 1.0 {
                return err(
                    &format!("{name}.k_cp"),
                    format!("a per-step relaxation must be at most 1, got {}", p.k_cp),
                );
            }
        }
        // The constants eqs. 26–28 fix: spray is ballistic, foam has no gravity and no
        // buoyancy, bubbles feel gravity. (The paper's scene 3 lists a foam buoyancy of 0.5
        // that eq. 27 never uses; scheme.md §3, erratum.)
        for (field, v, fixed, why) in [
            (
                "spray.k_ext",
                self.spray.k_ext,
                1.0,
                "spray is ballistic (eq. 26)",
            ),
            (
                "spray.k_b",
                self.spray.k_b,
                0.0,
                "spray is ballistic (eq. 26)",
            ),
            (
                "spray.k_cp",
                self.spray.k_cp,
                0.0,
                "spray is ballistic (eq. 26)",
            ),
            (
                "foam.k_ext",
                self.foam.k_ext,
                0.0,
                "foam rides the fluid (eq. 27)",
            ),
            (
                "foam.k_b",
                self.foam.k_b,
                0.0,
                "foam rides the fluid (eq. 27)",
            ),
            (
                "bubble.k_ext",
                self.bubble.k_ext,
                1.0,
                "bubbles feel gravity (eq. 28)",
            ),
        ] {
            if v != fixed {
                return err(field, format!("must be {fixed}: {why}, got {v}"));
            }
        }
        if self.neighbours[1] < self.neighbours[0] {
            return err(
                "neighbours",
                format!(
                    "the bubble threshold {} is below the spray threshold {}",
                    self.neighbours[1], self.neighbours[0]
                ),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_constants_eqs_26_to_28_fix_cannot_be_changed() {
        assert!(DiffuseConfig::default().validate().is_ok());
        let field = |c: DiffuseConfig| c.validate().expect_err("invalid").field;
        let mut c = DiffuseConfig::default();
        c.spray.k_cp = 0.5;
        assert_eq!(field(c), "spray.k_cp");
        let mut c = DiffuseConfig::default();
        c.foam.k_b = 0.5;
        assert_eq!(field(c), "foam.k_b");
        let mut c = DiffuseConfig::default();
        c.bubble.k_ext = 0.0;
        assert_eq!(field(c), "bubble.k_ext");
        // The per-kind parameters the equations leave free.
        let mut c = DiffuseConfig::default();
        (c.foam.k_cp, c.bubble.k_b, c.bubble.k_cp, c.spray.k_t) = (0.9, 0.3, 0.6, 0.67);
        assert!(c.validate().is_ok());
    }
}
