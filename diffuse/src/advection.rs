//! One-way advection of diffuse particles (the paper's section 4.2, Algorithm 1 lines
//! 18–26; scheme.md §3). Each diffuse particle looks up fluid neighbours through the
//! fluid's own grid; the fluid never sees it.

use crate::config::{DiffuseConfig, KindParams};
use crate::fluid::{FluidState, Obstacles};
use crate::particles::{DiffuseParticles, Fate, Kind};
use rayon::prelude::*;
use sph_core::nalgebra::Vector3;

/// The kind of a diffuse particle with `n` fluid neighbours: spray below `thresholds[0]`,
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

/// Whether the segment `a → b` comes within `2r` of a boundary particle: sampled every `r`,
/// so a path through a surface sampled at spacing `2r` is always caught (the surface is
/// everywhere within `√2·r` of a particle).
fn hits_obstacle(obstacles: &Obstacles, a: &Vector3<f32>, b: &Vector3<f32>, r: f32) -> bool {
    let reach = 2.0 * r;
    let samples = ((b - a).norm() / r).ceil().max(1.0) as usize;
    (0..=samples).any(|k| {
        let x = a.lerp(b, k as f32 / samples as f32);
        let mut hit = false;
        for set in obstacles.sets.iter().flatten() {
            set.grid
                .for_each_neighbor(&x, reach, set.positions, |_, _| hit = true);
        }
        hit
    })
}

/// Advances every diffuse particle by `dt`: counts its fluid neighbours within `h` and
/// classifies it, averages the fluid velocity `ṽ_f = Σ v_f W / Σ W` (eq. 23; 0 without
/// neighbours), updates its velocity (eq. 24) with its kind's constants — spray's for all
/// when `coupling` is off — and its position (eq. 25), and decays its lifetime by `k_t·Δt`
/// (eq. 29). Marks each particle's fate: expired (`t_remain < 0`), left the domain, or hit a
/// body (its path came within `2r` of a boundary particle: it is deleted rather than left
/// inside a solid).
pub fn advect(
    particles: &mut DiffuseParticles,
    fluid: &FluidState,
    config: &DiffuseConfig,
    dt: f32,
) {
    let (lo, hi) = (
        Vector3::from(fluid.domain.min),
        Vector3::from(fluid.domain.max),
    );
    let g = fluid.gravity;
    let r = fluid.particle_radius;
    let (x, v, life, kind, fate) = particles.columns_mut();
    x.par_iter_mut()
        .zip(v.par_iter_mut())
        .zip(life.par_iter_mut())
        .zip(kind.par_iter_mut())
        .zip(fate.par_iter_mut())
        .with_min_len(256)
        .for_each(|((((x, v), life), kind), fate)| {
            let mut n = 0u32;
            let mut sum_w = 0.0_f32;
            let mut sum_wv = Vector3::zeros();
            fluid.for_each_neighbor_of_point(x, |j, xj| {
                let w = fluid.kernel.w((*x - xj).norm());
                n += 1;
                sum_w += w;
                sum_wv += fluid.velocities[j] * w;
            });
            let k = if config.coupling {
                classify(n, config.neighbours)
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
            *fate = if *life < 0.0 {
                Fate::Expired
            } else if (0..3).any(|a| new_x[a] < lo[a] || new_x[a] > hi[a]) {
                Fate::LeftDomain
            } else if fluid
                .obstacles
                .is_some_and(|o| hits_obstacle(&o, x, &new_x, r))
            {
                Fate::HitBoundary
            } else {
                Fate::Alive
            };
            *v = new_v;
            *x = new_x;
        });
}

#[cfg(test)]
mod tests {
    use super::*;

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
