//! Initialization sources shared by both back ends. `--init gt` (the default on streams with
//! ground truth, as OpenVINS's and Basalt's simulators do) takes the first state from the
//! dataset's ground truth at the first frame.

use geometry::{SE3, Scalar};
use imu::NavState;
use nalgebra::Vector3;
use trajectory::NavStateRecord;

/// Ground-truth navigation states, time-sorted, interpolated on demand.
#[derive(Clone, Debug, Default)]
pub struct GroundTruth {
    rows: Vec<NavStateRecord>,
}

impl GroundTruth {
    /// From rows (sorted here by time; duplicates keep the first).
    pub fn new(mut rows: Vec<NavStateRecord>) -> Self {
        rows.sort_by_key(|r| r.t_ns);
        rows.dedup_by_key(|r| r.t_ns);
        Self { rows }
    }
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }
    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
    /// The rows.
    pub fn rows(&self) -> &[NavStateRecord] {
        &self.rows
    }
    /// The state at `t_ns`, linearly interpolated (poses on SE3 by [`SE3::interpolate`],
    /// velocity and biases linearly) between the bracketing rows; `None` outside their span.
    pub fn state_at<S: Scalar>(&self, t_ns: i64) -> Option<NavState<S>> {
        let k = self.rows.partition_point(|r| r.t_ns < t_ns);
        let a = self.rows.get(k)?;
        let s = if a.t_ns == t_ns {
            nav(a, a, 0.0)
        } else {
            let p = self.rows.get(k.checked_sub(1)?)?;
            let u = (t_ns - p.t_ns) as f64 / (a.t_ns - p.t_ns) as f64;
            nav(p, a, u)
        };
        Some(NavState { t_ns, ..s }.cast())
    }
}

fn nav(a: &NavStateRecord, b: &NavStateRecord, u: f64) -> NavState<f64> {
    let lerp = |x: &Vector3<f64>, y: &Vector3<f64>| x + (y - x) * u;
    NavState {
        t_ns: a.t_ns,
        t_w_i: SE3::interpolate(&a.pose, &b.pose, u),
        vel_w: lerp(&a.vel, &b.vel),
        bias_gyro: lerp(&a.bias_gyro, &b.bias_gyro),
        bias_accel: lerp(&a.bias_accel, &b.bias_accel),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::SO3;

    fn row(t_ns: i64, x: f64, yaw: f64) -> NavStateRecord {
        NavStateRecord {
            t_ns,
            pose: SE3::new(
                SO3::exp(&Vector3::new(0.0, 0.0, yaw)),
                Vector3::new(x, 0.0, 0.0),
            ),
            vel: Vector3::new(x, 0.0, 0.0),
            bias_gyro: Vector3::zeros(),
            bias_accel: Vector3::new(0.0, 0.0, x),
        }
    }

    #[test]
    fn interpolates_and_refuses_outside() {
        let gt = GroundTruth::new(vec![row(200, 2.0, 0.2), row(100, 1.0, 0.1)]);
        let s = gt.state_at::<f64>(150).unwrap();
        assert_eq!(s.t_ns, 150);
        assert!((s.t_w_i.t.x - 1.5).abs() < 1e-12);
        assert!((s.t_w_i.r.log().z - 0.15).abs() < 1e-12);
        assert!((s.vel_w.x - 1.5).abs() < 1e-12 && (s.bias_accel.z - 1.5).abs() < 1e-12);
        assert!((gt.state_at::<f32>(100).unwrap().t_w_i.t.x - 1.0).abs() < 1e-7);
        assert!(gt.state_at::<f64>(99).is_none());
        assert!(gt.state_at::<f64>(201).is_none());
    }
}
