//! The cubic spline kernel (Monaghan 1992), in the convention SPlisHSPlasH uses: the support
//! radius `h` is the distance at which the kernel reaches zero.
//!
//! With `q = |x|/h` and `σ = 8/(π h³)`:
//!
//! ```text
//! W(q) = σ (6q³ − 6q² + 1)   for 0 ≤ q ≤ ½
//!      = σ 2(1 − q)³         for ½ < q ≤ 1
//!      = 0                   otherwise
//! ```
//!
//! (`scheme.md` §1, the paper's eq. 5 uses it for density, eq. 6 its gradient for pressure.)

use nalgebra::Vector3;
use wide::f32x8;

/// Cubic spline kernel with compact support radius `h`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubicSpline {
    h: f32,
    inv_h: f32,
    h2: f32,
    sigma: f32,
    /// `6σ/h`, the factor shared by both branches of the gradient.
    grad_factor: f32,
}

impl CubicSpline {
    /// A kernel with support radius `h` (> 0).
    pub fn new(h: f32) -> Self {
        let sigma = 8.0 / (std::f32::consts::PI * h * h * h);
        Self {
            h,
            inv_h: 1.0 / h,
            h2: h * h,
            sigma,
            grad_factor: 6.0 * sigma / h,
        }
    }

    /// The support radius `h`.
    pub fn support_radius(&self) -> f32 {
        self.h
    }

    /// `W(r)` for a distance `r ≥ 0`.
    #[inline]
    pub fn w(&self, r: f32) -> f32 {
        let q = r * self.inv_h;
        if q <= 0.5 {
            let q2 = q * q;
            self.sigma * (6.0 * (q2 * q - q2) + 1.0)
        } else if q <= 1.0 {
            let t = 1.0 - q;
            self.sigma * 2.0 * t * t * t
        } else {
            0.0
        }
    }

    /// `W(0)`, a particle's contribution to its own sums.
    #[inline]
    pub fn w_zero(&self) -> f32 {
        self.sigma
    }

    /// `∇W(x)` for the offset `x = xᵢ − xⱼ` whose length `r = |x|` the caller has already
    /// computed. Zero at `r = 0` and outside the support.
    ///
    /// `dW/dr = 6σ/h (3q² − 2q)` for `q ≤ ½` and `−6σ/h (1 − q)²` for `½ < q ≤ 1`; the
    /// gradient is `dW/dr · x/r`. It is odd in `x`: `∇W(−x) = −∇W(x)` bit for bit, which the
    /// solver's momentum conservation relies on.
    #[inline]
    pub fn grad(&self, x: &Vector3<f32>, r: f32) -> Vector3<f32> {
        x * self.grad_over_r(r)
    }

    /// `(dW/dr)/r`, the scalar that multiplies the offset in [`CubicSpline::grad`].
    #[inline]
    pub fn grad_over_r(&self, r: f32) -> f32 {
        let q = r * self.inv_h;
        if r <= 1e-9 * self.h || q > 1.0 {
            return 0.0;
        }
        let dwdr = if q <= 0.5 {
            self.grad_factor * q * (3.0 * q - 2.0)
        } else {
            let t = 1.0 - q;
            -self.grad_factor * t * t
        };
        dwdr / r
    }

    /// `W` at eight squared distances at once, without branches (both pieces are computed
    /// and one is selected), for the lane loops of [`crate::lanes`]. Bit-equal to
    /// [`CubicSpline::w`]`(√r2)` inside the support, 0 outside it.
    #[inline(always)]
    pub fn w_lanes(&self, r2: f32x8) -> f32x8 {
        let q = r2.sqrt() * f32x8::splat(self.inv_h);
        let q2 = q * q;
        let t = (f32x8::ONE - q).max(f32x8::ZERO);
        let sigma = f32x8::splat(self.sigma);
        let inner = sigma * (f32x8::splat(6.0) * (q2 * q - q2) + f32x8::ONE);
        let outer = sigma * f32x8::splat(2.0) * t * t * t;
        q.simd_le(f32x8::HALF).bitselect(inner, outer)
    }

    /// [`CubicSpline::grad_over_r`] at eight squared distances at once, without branches
    /// (see [`CubicSpline::w_lanes`]). Bit-equal inside the support; ±0 outside it and at
    /// `r = 0`.
    #[inline(always)]
    pub fn grad_over_r_lanes(&self, r2: f32x8) -> f32x8 {
        let r = r2.sqrt();
        let q = r * f32x8::splat(self.inv_h);
        let t = (f32x8::ONE - q).max(f32x8::ZERO);
        let gf = f32x8::splat(self.grad_factor);
        let inner = gf * q * (f32x8::splat(3.0) * q - f32x8::splat(2.0));
        let outer = -gf * t * t;
        let g = q.simd_le(f32x8::HALF).bitselect(inner, outer) / r;
        r.simd_gt(f32x8::splat(1e-9 * self.h))
            .bitselect(g, f32x8::ZERO)
    }

    /// `h²`, for distance tests against squared lengths.
    #[inline]
    pub fn support_radius_squared(&self) -> f32 {
        self.h2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Midpoint-rule integral of `W` over a cube that encloses the support.
    fn integrate(k: &CubicSpline, n: usize) -> f64 {
        let h = k.support_radius() as f64;
        let dx = 2.0 * h / n as f64;
        let mut sum = 0.0;
        for i in 0..n {
            for j in 0..n {
                for l in 0..n {
                    let x = -h + (i as f64 + 0.5) * dx;
                    let y = -h + (j as f64 + 0.5) * dx;
                    let z = -h + (l as f64 + 0.5) * dx;
                    let r = (x * x + y * y + z * z).sqrt();
                    sum += k.w(r as f32) as f64;
                }
            }
        }
        sum * dx * dx * dx
    }

    #[test]
    fn integrates_to_one() {
        for h in [0.05_f32, 1.0, 3.0] {
            let k = CubicSpline::new(h);
            let integral = integrate(&k, 120);
            assert!((integral - 1.0).abs() < 2e-3, "h = {h}: ∫W = {integral}");
        }
    }

    #[test]
    fn values_by_hand() {
        let k = CubicSpline::new(2.0);
        let sigma = 8.0 / (std::f32::consts::PI * 8.0);
        assert!((k.w(0.0) - sigma).abs() < 1e-7);
        // q = ½: both branches give σ/4.
        assert!((k.w(1.0) - sigma / 4.0).abs() < 1e-7);
        // q = ¾: 2(¼)³ σ = σ/32.
        assert!((k.w(1.5) - sigma / 32.0).abs() < 1e-7);
        assert_eq!(k.w(2.0), 0.0);
    }

    #[test]
    fn support_is_compact() {
        let k = CubicSpline::new(0.1);
        for r in [0.1_f32, 0.100001, 0.2, 10.0] {
            assert_eq!(k.w(r), 0.0, "W({r})");
            assert_eq!(k.grad(&Vector3::new(r, 0.0, 0.0), r), Vector3::zeros());
        }
        assert!(k.w(0.0999) > 0.0);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let k = CubicSpline::new(1.0);
        let eps = 1e-3_f64;
        for &(x, y, z) in &[
            (0.1, 0.2, -0.1),
            (0.3, -0.2, 0.1),
            (-0.5, 0.4, 0.2),
            (0.6, 0.1, -0.3),
            (0.05, 0.0, 0.9),
        ] {
            let p = Vector3::new(x as f32, y as f32, z as f32);
            let g = k.grad(&p, p.norm());
            let w64 = |q: [f64; 3]| {
                let r = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                k.w(r as f32) as f64
            };
            for axis in 0..3 {
                let mut a = [x, y, z];
                let mut b = [x, y, z];
                a[axis] += eps;
                b[axis] -= eps;
                let fd = (w64(a) - w64(b)) / (2.0 * eps);
                assert!(
                    (fd - g[axis] as f64).abs() < 2e-3 * k.w_zero() as f64,
                    "axis {axis} at {p:?}: fd {fd}, analytic {}",
                    g[axis]
                );
            }
        }
    }

    #[test]
    fn gradient_is_odd() {
        let k = CubicSpline::new(0.05);
        let a = Vector3::new(0.011_f32, -0.017, 0.004);
        let b = -a;
        assert_eq!(k.grad(&a, a.norm()), -k.grad(&b, b.norm()));
    }

    #[test]
    fn lane_forms_equal_the_scalar_ones() {
        let k = CubicSpline::new(0.05);
        // Through both pieces, the joint at q = ½, the edge of the support and beyond.
        let r: Vec<f32> = (0..1208).map(|n| n as f32 * 0.05 / 1000.0).collect();
        for chunk in r.chunks(8) {
            let r2: [f32; 8] = std::array::from_fn(|l| chunk[l] * chunk[l]);
            let (w, g) = (
                k.w_lanes(f32x8::new(r2)),
                k.grad_over_r_lanes(f32x8::new(r2)),
            );
            let lanes = r2.iter().zip(w.as_array()).zip(g.as_array());
            for ((&r2, &w), &g) in lanes {
                let r = r2.sqrt();
                assert_eq!(w, k.w(r), "W at r = {r}");
                assert_eq!(g.abs(), k.grad_over_r(r).abs(), "∇W/r at r = {r}");
            }
        }
        // Padding lanes sit 10¹⁸ m away: finite, zero.
        let far = f32x8::splat(3.0e36);
        assert_eq!(k.w_lanes(far), f32x8::ZERO);
        assert_eq!(k.grad_over_r_lanes(far).abs(), f32x8::ZERO);
    }
}
