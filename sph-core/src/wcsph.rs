//! Weakly compressible SPH (Becker & Teschner 2007, "Weakly compressible SPH for free surface
//! flows"): density by summation, the Tait equation of state, the symmetric pressure force and
//! Monaghan's artificial viscosity, with Akinci 2012 boundary particles.
//!
//! Every function gathers: each fluid particle sums over its own neighbours, in the fixed
//! order the grid gives, and writes only its own entry. There are no atomics and the result
//! does not depend on the number of threads.

use crate::{CubicSpline, Grid, NeighborCells};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Work per rayon task, in particles: large enough to amortise scheduling.
pub(crate) const MIN_CHUNK: usize = 256;

/// The constants of a step, derived once from the configuration.
#[derive(Clone, Debug)]
pub(crate) struct Params {
    pub kernel: CubicSpline,
    pub h: f32,
    pub h2: f32,
    pub mass: f32,
    pub rest_density: f32,
    /// `B = ρ0 c²/γ` (eq. 3).
    pub stiffness: f32,
    pub speed_of_sound: f32,
    pub alpha: f32,
    pub alpha_boundary: f32,
    pub gravity: Vector3<f32>,
}

/// One layer of boundary particles as a step reads it.
pub(crate) struct BoundaryLayer<'a> {
    pub grid: &'a Grid,
    /// Fluid cell → neighbouring cells of this layer.
    pub cells: &'a NeighborCells,
    pub x: &'a [Vector3<f32>],
    /// Empty for a layer at rest.
    pub v: &'a [Vector3<f32>],
    pub volume: &'a [f32],
}

/// The grids and cell adjacencies of one step.
pub(crate) struct Neighbourhood<'a> {
    pub fluid: &'a Grid,
    /// Fluid cell → neighbouring fluid cells.
    pub fluid_fluid: &'a NeighborCells,
    /// The static and the moving boundary particles.
    pub boundary: [BoundaryLayer<'a>; 2],
}

/// Calls `f(j)` for every particle of `grid` in `cells`.
#[inline(always)]
pub(crate) fn for_each_in(grid: &Grid, cells: &[u32], mut f: impl FnMut(usize)) {
    let order = grid.order();
    for &c in cells {
        for &j in &order[grid.cell_range(c as usize)] {
            f(j as usize);
        }
    }
}

/// The Tait equation of state, `p = B((ρ/ρ0)^γ − 1)` with `γ = 7` (the paper's eq. 3 with the
/// sign erratum of scheme.md §1), clamped at 0 so free surfaces do not attract (**[choice]**).
#[inline]
pub fn tait_pressure(density: f32, rest_density: f32, stiffness: f32) -> f32 {
    let ratio = density / rest_density;
    (stiffness * (ratio.powi(7) - 1.0)).max(0.0)
}

/// Density by summation, `ρ_i = Σ_j m_j W_ij + Σ_b Ψ_b W_ib` (the paper's eq. 5 with the
/// boundary term of Akinci 2012, eq. 6), then pressure (eq. 3) and `p_i/ρ_i²`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn density_pressure(
    p: &Params,
    nb: &Neighbourhood,
    x: &[Vector3<f32>],
    density: &mut [f32],
    pressure: &mut [f32],
    pressure_term: &mut [f32],
) {
    density
        .par_iter_mut()
        .zip(pressure.par_iter_mut())
        .zip(pressure_term.par_iter_mut())
        .enumerate()
        .with_min_len(MIN_CHUNK)
        .for_each(|(i, ((rho, pres), pr))| {
            let xi = x[i];
            let cell = nb.fluid.cell_of(i);
            let mut fluid_sum = 0.0;
            for_each_in(nb.fluid, nb.fluid_fluid.of(cell), |j| {
                let r2 = (xi - x[j]).norm_squared();
                if r2 < p.h2 {
                    fluid_sum += p.kernel.w(r2.sqrt());
                }
            });
            let mut boundary_sum = 0.0;
            for layer in &nb.boundary {
                if layer.x.is_empty() {
                    continue;
                }
                for_each_in(layer.grid, layer.cells.of(cell), |b| {
                    let r2 = (xi - layer.x[b]).norm_squared();
                    if r2 < p.h2 {
                        boundary_sum += layer.volume[b] * p.kernel.w(r2.sqrt());
                    }
                });
            }
            let d = p.mass * fluid_sum + p.rest_density * boundary_sum;
            let pi = tait_pressure(d, p.rest_density, p.stiffness);
            *rho = d;
            *pres = pi;
            *pr = pi / (d * d);
        });
}

/// The acceleration of fluid particle `i` due to boundary particle `b`: pressure,
/// `−Ψ_b (p_i/ρ_i²) ∇W_ib` (Akinci 2012, eq. 10), and boundary viscosity,
/// `−Ψ_b Π_ib ∇W_ib` with `Π_ib = −ν (v_ib·x_ib)/(|x_ib|² + 0.01h²)` for approaching pairs
/// and `ν = α_b h c/(2ρ_i)` (Akinci 2012, eqs. 11–12). `None` outside the support.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn boundary_pair_acceleration(
    p: &Params,
    xi: &Vector3<f32>,
    vi: &Vector3<f32>,
    rho_i: f32,
    pr_i: f32,
    xb: &Vector3<f32>,
    vb: &Vector3<f32>,
    volume_b: f32,
) -> Option<Vector3<f32>> {
    let xib = xi - xb;
    let r2 = xib.norm_squared();
    if r2 >= p.h2 {
        return None;
    }
    let psi = p.rest_density * volume_b;
    let grad = xib * p.kernel.grad_over_r(r2.sqrt());
    let mut s = psi * pr_i;
    if p.alpha_boundary > 0.0 {
        let vx = (vi - vb).dot(&xib);
        if vx < 0.0 {
            let nu = p.alpha_boundary * p.h * p.speed_of_sound / (2.0 * rho_i);
            s += psi * (-nu * vx / (r2 + 0.01 * p.h2));
        }
    }
    Some(grad * -s)
}

/// Accelerations: gravity, the symmetric pressure force
/// `−Σ_j m (p_i/ρ_i² + p_j/ρ_j²) ∇W_ij` (the paper's eq. 6 in the form of Becker & Teschner
/// 2007, eq. 6), Monaghan's artificial viscosity `−Σ_j m Π_ij ∇W_ij` with
/// `Π_ij = −ν (v_ij·x_ij)/(|x_ij|² + 0.01h²)` for approaching pairs and
/// `ν = 2αhc/(ρ_i + ρ_j)` (Becker & Teschner 2007, eqs. 10–11; `h` is our support radius),
/// and the boundary terms. Each pair term is written so that the `j → i` term is the exact
/// negation of the `i → j` term, so momentum is conserved to round-off.
#[allow(clippy::too_many_arguments)]
pub(crate) fn accelerations(
    p: &Params,
    nb: &Neighbourhood,
    x: &[Vector3<f32>],
    v: &[Vector3<f32>],
    density: &[f32],
    pressure_term: &[f32],
    acceleration: &mut [Vector3<f32>],
) {
    let visc = 2.0 * p.alpha * p.h * p.speed_of_sound;
    let eps = 0.01 * p.h2;
    acceleration
        .par_iter_mut()
        .enumerate()
        .with_min_len(MIN_CHUNK)
        .for_each(|(i, acc)| {
            let (xi, vi, rho_i, pr_i) = (x[i], v[i], density[i], pressure_term[i]);
            let cell = nb.fluid.cell_of(i);
            let mut a = Vector3::zeros();
            for_each_in(nb.fluid, nb.fluid_fluid.of(cell), |j| {
                let xij = xi - x[j];
                let r2 = xij.norm_squared();
                if r2 >= p.h2 || j == i {
                    return;
                }
                let grad = xij * p.kernel.grad_over_r(r2.sqrt());
                let mut s = pr_i + pressure_term[j];
                if visc > 0.0 {
                    let vx = (vi - v[j]).dot(&xij);
                    if vx < 0.0 {
                        s += -(visc / (rho_i + density[j])) * vx / (r2 + eps);
                    }
                }
                a -= grad * (p.mass * s);
            });
            for layer in &nb.boundary {
                if layer.x.is_empty() {
                    continue;
                }
                let at_rest = layer.v.is_empty();
                for_each_in(layer.grid, layer.cells.of(cell), |b| {
                    let vb = if at_rest {
                        Vector3::zeros()
                    } else {
                        layer.v[b]
                    };
                    if let Some(ab) = boundary_pair_acceleration(
                        p,
                        &xi,
                        &vi,
                        rho_i,
                        pr_i,
                        &layer.x[b],
                        &vb,
                        layer.volume[b],
                    ) {
                        a += ab;
                    }
                });
            }
            *acc = a + p.gravity;
        });
}

/// The force on each boundary particle of the moving layer: the negated sum, over its fluid
/// neighbours `i`, of `m_i` times the acceleration that particle received from it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn boundary_reactions(
    p: &Params,
    boundary_grid: &Grid,
    boundary_fluid: &NeighborCells,
    fluid_grid: &Grid,
    x: &[Vector3<f32>],
    v: &[Vector3<f32>],
    density: &[f32],
    pressure_term: &[f32],
    boundary_x: &[Vector3<f32>],
    boundary_v: &[Vector3<f32>],
    boundary_volume: &[f32],
    forces: &mut [Vector3<f32>],
) {
    forces
        .par_iter_mut()
        .enumerate()
        .with_min_len(MIN_CHUNK)
        .for_each(|(b, force)| {
            let mut f = Vector3::zeros();
            let cell = boundary_grid.cell_of(b);
            for_each_in(fluid_grid, boundary_fluid.of(cell), |i| {
                if let Some(a) = boundary_pair_acceleration(
                    p,
                    &x[i],
                    &v[i],
                    density[i],
                    pressure_term[i],
                    &boundary_x[b],
                    &boundary_v[b],
                    boundary_volume[b],
                ) {
                    f -= a * p.mass;
                }
            });
            *force = f;
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tait_by_hand() {
        // ρ0 = 1000, c = 10 → B = 1000·100/7.
        let b = 1000.0 * 100.0 / 7.0;
        assert_eq!(tait_pressure(1000.0, 1000.0, b), 0.0);
        // 1% compression: B(1.01⁷ − 1) = B·0.0721354…
        let p = tait_pressure(1010.0, 1000.0, b);
        assert!((p - b * 0.072_135_4).abs() < 0.05, "{p}");
        // Expansion is clamped, not negative.
        assert_eq!(tait_pressure(950.0, 1000.0, b), 0.0);
    }
}
