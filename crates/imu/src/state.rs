//! The navigation state of one IMU frame.

use geometry::{SE3, SO3, Scalar};
use nalgebra::{SVector, Vector3};

/// Pose, velocity and biases of the IMU at one time.
///
/// Tangent (15): `[δp, δφ, δv, δbg, δba]`, applied by [`NavState::boxplus`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState<S: Scalar> {
    /// Time stamp, ns.
    pub t_ns: i64,
    /// IMU pose in the world, `T_w_i`.
    pub t_w_i: SE3<S>,
    /// IMU velocity in the world frame, m/s.
    pub vel_w: Vector3<S>,
    /// Gyroscope bias, rad/s.
    pub bias_gyro: Vector3<S>,
    /// Accelerometer bias, m/s².
    pub bias_accel: Vector3<S>,
}

impl<S: Scalar> NavState<S> {
    /// At rest at the origin with zero biases.
    pub fn identity(t_ns: i64) -> Self {
        Self {
            t_ns,
            t_w_i: SE3::identity(),
            vel_w: Vector3::zeros(),
            bias_gyro: Vector3::zeros(),
            bias_accel: Vector3::zeros(),
        }
    }

    /// Applies a tangent increment `[δp, δφ, δv, δbg, δba]`:
    /// `p ← p + δp`, `R ← exp(δφ)·R` (world-frame, Basalt's convention), the rest additive.
    pub fn boxplus(&self, d: &SVector<S, 15>) -> Self {
        let dp = d.fixed_rows::<3>(0).into_owned();
        let dphi = d.fixed_rows::<3>(3).into_owned();
        Self {
            t_ns: self.t_ns,
            t_w_i: SE3::new(SO3::exp(&dphi) * self.t_w_i.r, self.t_w_i.t + dp),
            vel_w: self.vel_w + d.fixed_rows::<3>(6),
            bias_gyro: self.bias_gyro + d.fixed_rows::<3>(9),
            bias_accel: self.bias_accel + d.fixed_rows::<3>(12),
        }
    }

    /// `self ⊟ other`: the tangent `d` with `other.boxplus(d) == self` (`δp = p − p₀`,
    /// `δφ = log(R R₀ᵀ)`, the rest differences).
    pub fn boxminus(&self, other: &Self) -> SVector<S, 15> {
        let mut d = SVector::<S, 15>::zeros();
        d.fixed_rows_mut::<3>(0)
            .copy_from(&(self.t_w_i.t - other.t_w_i.t));
        d.fixed_rows_mut::<3>(3)
            .copy_from(&(self.t_w_i.r * other.t_w_i.r.inverse()).log());
        d.fixed_rows_mut::<3>(6)
            .copy_from(&(self.vel_w - other.vel_w));
        d.fixed_rows_mut::<3>(9)
            .copy_from(&(self.bias_gyro - other.bias_gyro));
        d.fixed_rows_mut::<3>(12)
            .copy_from(&(self.bias_accel - other.bias_accel));
        d
    }

    /// Casts to another scalar type.
    pub fn cast<T: Scalar>(&self) -> NavState<T> {
        let c = |v: &Vector3<S>| v.map(|x| T::c(x.f64()));
        NavState {
            t_ns: self.t_ns,
            t_w_i: self.t_w_i.cast(),
            vel_w: c(&self.vel_w),
            bias_gyro: c(&self.bias_gyro),
            bias_accel: c(&self.bias_accel),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxplus_layout() {
        let s = NavState::<f64>::identity(5);
        let mut d = SVector::<f64, 15>::zeros();
        for i in 0..15 {
            d[i] = 0.01 * (i as f64 + 1.0);
        }
        let t = s.boxplus(&d);
        assert_eq!(t.t_ns, 5);
        assert!((t.t_w_i.t - Vector3::new(0.01, 0.02, 0.03)).norm() < 1e-15);
        assert!((t.t_w_i.r.log() - Vector3::new(0.04, 0.05, 0.06)).norm() < 1e-15);
        assert!((t.vel_w - Vector3::new(0.07, 0.08, 0.09)).norm() < 1e-15);
        assert!((t.bias_gyro - Vector3::new(0.10, 0.11, 0.12)).norm() < 1e-15);
        assert!((t.bias_accel - Vector3::new(0.13, 0.14, 0.15)).norm() < 1e-15);
        // rotation increment is on the left: exp(δφ)·R
        let r0 = SO3::exp(&Vector3::new(0.3, -0.2, 0.5));
        let s1 = NavState {
            t_w_i: SE3::new(r0, Vector3::zeros()),
            ..s
        };
        let dr = Vector3::new(0.01, 0.02, -0.03);
        let mut d2 = SVector::<f64, 15>::zeros();
        d2.fixed_rows_mut::<3>(3).copy_from(&dr);
        let got = s1.boxplus(&d2).t_w_i.r;
        let want = SO3::exp(&dr) * r0;
        assert!((got.matrix() - want.matrix()).norm() < 1e-15);
        let c: NavState<f32> = t.cast();
        assert!((c.vel_w.x - 0.07).abs() < 1e-7);
    }
}
