//! Two-view triangulation of a point in the host camera.

use geometry::SE3;
use nalgebra::{Matrix2, Vector2, Vector3};
use sqrt::SqrtScalar;

/// Midpoint triangulation of unit bearings `b_h` (host camera) and `b_o` (other camera), with
/// `t_h_o` mapping the other camera into the host: least squares of
/// `d_h·b_h = d_o·R b_o + t`. Returns the point in the host camera, or `None` if the rays are
/// (nearly) parallel or the point is behind either camera.
pub fn triangulate<S: SqrtScalar>(
    b_h: &Vector3<S>,
    b_o: &Vector3<S>,
    t_h_o: &SE3<S>,
) -> Option<Vector3<S>> {
    let rb = t_h_o.r.act(b_o);
    let t = t_h_o.t;
    // normal equations of [b_h, −rb]·[d_h, d_o]ᵀ = t
    let a = Matrix2::new(b_h.dot(b_h), -b_h.dot(&rb), -b_h.dot(&rb), rb.dot(&rb));
    let det = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
    if det.f64().is_nan() || det.f64() <= 1e-9 {
        return None;
    }
    let rhs = Vector2::new(b_h.dot(&t), -rb.dot(&t));
    let d = a.try_inverse()? * rhs;
    if !(d[0] > S::zero() && d[1] > S::zero()) {
        return None;
    }
    let p = (b_h * d[0] + rb * d[1] + t) * S::c(0.5);
    p.iter().all(|v| v.finite()).then_some(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::SO3;

    #[test]
    fn recovers_a_point_and_rejects_parallel_rays() {
        let t_h_o = SE3::new(
            SO3::exp(&Vector3::new(0.01, -0.02, 0.03)),
            Vector3::new(0.11, 0.0, 0.0),
        );
        let p_h = Vector3::new(0.4, -0.3, 5.0);
        let p_o = t_h_o.inverse().act(&p_h);
        let got = triangulate(&p_h.normalize(), &p_o.normalize(), &t_h_o).unwrap();
        assert!((got - p_h).norm() < 1e-9, "{got}");
        let none = triangulate(
            &p_h.normalize(),
            &p_h.normalize(),
            &SE3::from_translation(Vector3::new(1e-9, 0.0, 0.0)),
        );
        assert!(none.is_none());
        // behind the cameras
        let back = triangulate(&(-p_h).normalize(), &(-p_o).normalize(), &t_h_o);
        assert!(back.is_none());
    }
}
