//! Initialization, in one place for both back ends ([`Initializer`]):
//! - `gt`: the first state from the dataset's ground truth at the first frame (the default on
//!   simulated measurement streams, as OpenVINS's and Basalt's simulators do);
//! - `data`, static VIO ([`static_init`]): the IMU at rest over the last second (a motion test
//!   on the accelerometer spread and the mean rotation rate) gives the gravity direction
//!   (roll, pitch; yaw and position 0) and the gyro bias, with zero velocity;
//! - `data`, dynamic VIO ([`crate::dyninit`], Dong-Si & Mourikis 2012 as in OpenVINS): when
//!   static initialization refuses because of motion, a linear solve over the last
//!   `dynamic.window_s` of frames (bearings of every camera, gyro-integrated rotations) gives
//!   gravity in the first frame and its velocity, with the |g| constraint; the back end starts
//!   at the newest frame of the window. Needs the frames: [`Initializer::try_init_frame`] and
//!   the cameras ([`Initializer::set_rig`]);
//! - VO: the first frame at the identity (or at the ground-truth pose with `gt`).
//!
//! Static initialization is preferred (tried first at every frame). [`InitMode::DataOrGt`]
//! falls back to the ground truth after `wait_s` (plus the dynamic window when dynamic
//! initialization can run) without either; the report's events say which happened.

use crate::dyninit::{DynamicBuffer, DynamicInitConfig, InitRig};
use geometry::{SE3, SO3, Scalar};
use imu::NavState;
use measurement::{FeatureFrame, ImuSample};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use trajectory::NavStateRecord;

/// Static-initialization parameters (the IMU at rest).
/// (`dynamic` holds the dynamic initialization's parameters.)
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StaticInitConfig {
    /// IMU window before the frame, s (at least half of it must be covered).
    pub window_s: f64,
    /// At rest: the norm of the per-axis accelerometer standard deviations at most this, m/s²
    /// (EuRoC's MAV on the ground with its rotors spinning: 1.1; OpenVINS's EuRoC threshold on
    /// the same statistic is 1.5).
    pub max_accel_std: f64,
    /// At rest: the mean rotation rate (gyro bias included) at most this, rad/s.
    pub max_gyro_mean: f64,
    /// At rest: the mean specific force within this of standard gravity, m/s².
    pub max_gravity_error: f64,
    /// With a ground-truth fallback ([`InitMode::DataOrGt`]): seconds of frames without a rest
    /// window before the ground truth is used (plus `dynamic.window_s` when dynamic
    /// initialization can run).
    pub wait_s: f64,
    /// Dynamic initialization (the platform moving), tried when the motion test refuses.
    pub dynamic: DynamicInitConfig,
}

impl Default for StaticInitConfig {
    fn default() -> Self {
        Self {
            window_s: 1.0,
            max_accel_std: 1.5,
            max_gyro_mean: 0.2,
            max_gravity_error: 1.0,
            wait_s: 1.0,
            dynamic: DynamicInitConfig::default(),
        }
    }
}

/// Standard gravity, m/s².
const G: f64 = 9.80665;

/// The rotation taking unit vector `a` onto unit vector `b` (the smallest one).
pub fn rotation_between(a: &Vector3<f64>, b: &Vector3<f64>) -> SO3<f64> {
    let c = a.cross(b);
    let s = c.norm();
    let d = a.dot(b);
    if s < 1e-12 {
        if d > 0.0 {
            return SO3::identity();
        }
        let axis = if a.x.abs() < 0.9 {
            a.cross(&Vector3::x()).normalize()
        } else {
            a.cross(&Vector3::y()).normalize()
        };
        return SO3::exp(&(axis * std::f64::consts::PI));
    }
    SO3::exp(&(c / s * s.atan2(d)))
}

/// Static VIO initialization at `t_ns` from `imu` (time-sorted): the samples of
/// `[t − window, t]` must span at least half the window and pass the motion test. Then
/// `R_w_i` takes the mean specific force onto +z (at rest it points up), the gyro bias is the
/// mean rotation rate, velocity, position, yaw and accelerometer bias are zero. `Err` says
/// why not (not enough data, or moving: the test's figures).
pub fn static_init(
    imu: &[ImuSample],
    t_ns: i64,
    cfg: &StaticInitConfig,
) -> Result<NavState<f64>, String> {
    let w_ns = (cfg.window_s * 1e9) as i64;
    let a = imu.partition_point(|s| s.t_ns < t_ns - w_ns);
    let b = imu.partition_point(|s| s.t_ns <= t_ns);
    let win = &imu[a..b];
    let span = match (win.first(), win.last()) {
        (Some(f), Some(l)) => l.t_ns - f.t_ns,
        _ => 0,
    };
    if win.len() < 10 || span < w_ns / 2 {
        return Err(format!(
            "{} IMU samples over {:.2} s before the frame (need {:.2} s)",
            win.len(),
            span as f64 * 1e-9,
            cfg.window_s * 0.5
        ));
    }
    let n = win.len() as f64;
    let acc: Vector3<f64> = win.iter().map(|s| s.accel).sum::<Vector3<f64>>() / n;
    let gyr: Vector3<f64> = win.iter().map(|s| s.gyro).sum::<Vector3<f64>>() / n;
    let var: Vector3<f64> = win
        .iter()
        .map(|s| (s.accel - acc).component_mul(&(s.accel - acc)))
        .sum::<Vector3<f64>>()
        / n;
    let acc_std = var.map(f64::sqrt).norm();
    let finite = acc.iter().chain(gyr.iter()).all(|v| v.is_finite()) && acc_std.is_finite();
    if !finite {
        return Err("non-finite IMU samples in the window".into());
    }
    if acc_std > cfg.max_accel_std
        || gyr.norm() > cfg.max_gyro_mean
        || (acc.norm() - G).abs() > cfg.max_gravity_error
    {
        return Err(format!(
            "moving: accelerometer spread {acc_std:.3} m/s² (max {}), mean rotation rate \
             {:.3} rad/s (max {}), |mean specific force| {:.3} m/s²",
            cfg.max_accel_std,
            gyr.norm(),
            cfg.max_gyro_mean,
            acc.norm()
        ));
    }
    let r = rotation_between(&acc.normalize(), &Vector3::z());
    Ok(NavState {
        t_ns,
        t_w_i: SE3::new(r, Vector3::zeros()),
        vel_w: Vector3::zeros(),
        bias_gyro: gyr,
        bias_accel: Vector3::zeros(),
    })
}

/// Where the first state comes from (`--init`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InitMode {
    /// The ground truth at the first frame (the data where it has none there).
    Gt,
    /// The data: static initialization (VIO) or the identity (VO).
    Data,
    /// The data, but the ground truth after `wait_s` without a rest window.
    DataOrGt,
}

/// A first state and how it was obtained (for the report's events).
#[derive(Clone, Debug, PartialEq)]
pub struct Initialized<S: Scalar> {
    /// The state at the frame.
    pub state: NavState<S>,
    /// One line: when and how.
    pub how: String,
}

/// The initialization both back ends use: give it the IMU samples and each frame (time and
/// observations, [`Initializer::try_init_frame`]) until it returns a state.
#[derive(Clone, Debug)]
pub struct Initializer {
    mode: InitMode,
    gt: Option<GroundTruth>,
    cfg: StaticInitConfig,
    first_t: Option<i64>,
    /// The last reason initialization was refused.
    last_refusal: Option<String>,
    /// Cameras for dynamic initialization ([`Initializer::set_rig`]).
    rig: Option<InitRig>,
    /// Frames of the dynamic-initialization window.
    dyn_buf: DynamicBuffer,
}

impl From<Option<GroundTruth>> for Initializer {
    /// `Some`: [`InitMode::Gt`]; `None`: [`InitMode::Data`] with default parameters.
    fn from(gt: Option<GroundTruth>) -> Self {
        match gt {
            Some(g) => Initializer::new(InitMode::Gt, Some(g), StaticInitConfig::default()),
            None => Initializer::new(InitMode::Data, None, StaticInitConfig::default()),
        }
    }
}

impl Initializer {
    /// An initializer; `gt` is needed by [`InitMode::Gt`] and [`InitMode::DataOrGt`].
    pub fn new(mode: InitMode, gt: Option<GroundTruth>, cfg: StaticInitConfig) -> Self {
        Self {
            mode,
            gt,
            cfg,
            first_t: None,
            last_refusal: None,
            rig: None,
            dyn_buf: DynamicBuffer::default(),
        }
    }

    /// The cameras (models, `T_i_c`) and gravity magnitude dynamic initialization uses; each
    /// back end sets them from its rig.
    pub fn set_rig(&mut self, rig: InitRig) {
        self.rig = Some(rig);
    }

    /// The mode.
    pub fn mode(&self) -> InitMode {
        self.mode
    }

    /// The ground truth, when it has one.
    pub fn ground_truth(&self) -> Option<&GroundTruth> {
        self.gt.as_ref()
    }

    /// Why initialization was last refused (static, then dynamic).
    pub fn last_refusal(&self) -> Option<&str> {
        self.last_refusal.as_deref()
    }

    /// Tries to initialize at frame time `t_ns` (IMU clock) with the samples so far (time-
    /// sorted; ignored for VO). `None`: not yet (the frame gets no estimate). Without the
    /// frame there is no dynamic initialization ([`Initializer::try_init_frame`]).
    pub fn try_init<S: Scalar>(
        &mut self,
        imu: &[ImuSample],
        t_ns: i64,
        vo: bool,
    ) -> Option<Initialized<S>> {
        self.try_init_inner(imu, t_ns, None, vo)
    }

    /// [`Initializer::try_init`] with the frame's observations: buffers it for dynamic
    /// initialization, tried when static initialization refuses because of motion (needs
    /// [`Initializer::set_rig`]). `t_ns` is the frame's IMU time (the back end's clock).
    pub fn try_init_frame<S: Scalar>(
        &mut self,
        imu: &[ImuSample],
        t_ns: i64,
        frame: &FeatureFrame,
        vo: bool,
    ) -> Option<Initialized<S>> {
        self.try_init_inner(imu, t_ns, Some(frame), vo)
    }

    fn try_init_inner<S: Scalar>(
        &mut self,
        imu: &[ImuSample],
        t_ns: i64,
        frame: Option<&FeatureFrame>,
        vo: bool,
    ) -> Option<Initialized<S>> {
        let first = *self.first_t.get_or_insert(t_ns);
        let from_gt = |gt: &GroundTruth, why: &str| {
            gt.state_at::<S>(t_ns).map(|mut s| {
                if vo {
                    s.vel_w = Vector3::zeros();
                }
                Initialized {
                    state: s,
                    how: format!("initialized from ground truth at {t_ns} ns{why}"),
                }
            })
        };
        if self.mode == InitMode::Gt
            && let Some(i) = self.gt.as_ref().and_then(|g| from_gt(g, ""))
        {
            return Some(i);
        }
        let gt_note = if self.mode == InitMode::Gt {
            " (no ground truth there)"
        } else {
            ""
        };
        if vo {
            return Some(Initialized {
                state: NavState::identity(t_ns),
                how: format!("VO: first frame at the identity pose at {t_ns} ns{gt_note}"),
            });
        }
        let dcfg = self.cfg.dynamic;
        let dynamic = match (&self.rig, frame) {
            (Some(rig), Some(f)) if dcfg.enabled => {
                self.dyn_buf.push(imu, t_ns, f, rig, &dcfg);
                true
            }
            _ => false,
        };
        let waited = (t_ns - first) as f64 * 1e-9;
        let why = match static_init(imu, t_ns, &self.cfg) {
            Ok(s) => {
                self.dyn_buf.clear();
                return Some(Initialized {
                    how: format!(
                        "static initialization at {t_ns} ns ({waited:.2} s after the first \
                         frame{gt_note}): IMU at rest, gravity direction and gyro bias \
                         [{:.4}, {:.4}, {:.4}] rad/s",
                        s.bias_gyro.x, s.bias_gyro.y, s.bias_gyro.z
                    ),
                    state: s.cast(),
                });
            }
            Err(why) => why,
        };
        let why = match (dynamic, why.starts_with("moving"), &self.rig) {
            (true, true, Some(rig)) => match self.dyn_buf.solve(rig, &dcfg) {
                Ok(d) => {
                    self.dyn_buf.clear();
                    let v = d.state.vel_w;
                    return Some(Initialized {
                        how: format!(
                            "dynamic initialization at {t_ns} ns ({waited:.2} s after the first \
                             frame{gt_note}) over {} frames ({:.2} s), {} features: gravity \
                             error {:.3} m/s² (unconstrained |g| − |g|), parallax {:.1}°, \
                             velocity [{:.3}, {:.3}, {:.3}] m/s ({:.3} m/s), gyro bias 0",
                            d.frames,
                            d.span_s,
                            d.features,
                            d.gravity_error,
                            d.parallax_deg,
                            v.x,
                            v.y,
                            v.z,
                            v.norm()
                        ),
                        state: d.state.cast(),
                    });
                }
                Err(dwhy) => format!("{why}; {dwhy}"),
            },
            _ => why,
        };
        let wait = self.cfg.wait_s + if dynamic { dcfg.window_s } else { 0.0 };
        let fallback = self.mode == InitMode::DataOrGt && waited >= wait;
        let r = if fallback {
            let note = if dynamic {
                "dynamic initialization refused too"
            } else {
                "dynamic initialization needs the frames and cameras"
            };
            self.gt.as_ref().and_then(|g| {
                from_gt(
                    g,
                    &format!(" (no rest window in the first {waited:.2} s: {why}; {note})"),
                )
            })
        } else {
            None
        };
        self.last_refusal = Some(why);
        r
    }
}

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

    fn imu_at(
        t0: i64,
        n: usize,
        f: impl Fn(usize) -> (Vector3<f64>, Vector3<f64>),
    ) -> Vec<ImuSample> {
        (0..n)
            .map(|k| {
                let (gyro, accel) = f(k);
                ImuSample {
                    t_ns: t0 + k as i64 * 5_000_000,
                    gyro,
                    accel,
                }
            })
            .collect()
    }

    #[test]
    fn static_init_finds_gravity_and_gyro_bias_and_refuses_motion() {
        // tilted IMU at rest with vibration (±1 m/s² alternating on y), gyro bias 0.01
        let r_true = SO3::exp(&Vector3::new(0.2, -0.1, 0.7));
        let f_up = r_true.inverse() * Vector3::new(0.0, 0.0, G);
        let bg = Vector3::new(0.01, -0.02, 0.005);
        let rest = imu_at(0, 300, |k| {
            let vib = if k % 2 == 0 { 1.0 } else { -1.0 };
            (bg, f_up + Vector3::new(0.0, vib, 0.0))
        });
        let cfg = StaticInitConfig::default();
        let s = static_init(&rest, 1_400_000_000, &cfg).unwrap();
        assert!((s.bias_gyro - bg).norm() < 1e-12);
        // gravity direction: R_w_i f_up = |f| z; roll and pitch as the truth (yaw free)
        // (the 201 samples of the window leave 1/201 m/s² of vibration in the mean: 5e-4 rad)
        let z = s.t_w_i.r * f_up.normalize();
        assert!((z - Vector3::z()).norm() < 1e-3, "{z}");
        assert_eq!(s.vel_w, Vector3::zeros());
        // too little data
        assert!(
            static_init(&rest, 300_000_000, &cfg)
                .unwrap_err()
                .contains("IMU samples")
        );
        // shaking (3 m/s²), rotating (0.5 rad/s) and free fall are moving
        let shake = imu_at(0, 300, |k| (bg, f_up * (1.0 + 0.3 * (k % 2) as f64)));
        assert!(
            static_init(&shake, 1_400_000_000, &cfg)
                .unwrap_err()
                .contains("moving")
        );
        let spin = imu_at(0, 300, |_| (Vector3::new(0.0, 0.0, 0.5), f_up));
        assert!(
            static_init(&spin, 1_400_000_000, &cfg)
                .unwrap_err()
                .contains("moving")
        );
        let fall = imu_at(0, 300, |_| (bg, f_up * 0.1));
        assert!(static_init(&fall, 1_400_000_000, &cfg).is_err());
        let nan = imu_at(0, 300, |_| (bg, Vector3::new(f64::NAN, 0.0, 0.0)));
        assert!(static_init(&nan, 1_400_000_000, &cfg).is_err());
    }

    #[test]
    fn initializer_modes() {
        let gt = GroundTruth::new(vec![row(0, 1.0, 0.1), row(2_000_000_000, 2.0, 0.2)]);
        let moving = imu_at(0, 400, |k| {
            (
                Vector3::new(0.0, 0.0, 0.5),
                Vector3::new(0.0, k as f64 * 0.01, G),
            )
        });
        let rest = imu_at(0, 400, |_| (Vector3::zeros(), Vector3::new(0.0, 0.0, G)));
        let cfg = StaticInitConfig::default();
        // gt: from the ground truth
        let mut i = Initializer::new(InitMode::Gt, Some(gt.clone()), cfg);
        let s = i.try_init::<f64>(&moving, 1_000_000_000, false).unwrap();
        assert!((s.state.t_w_i.t.x - 1.5).abs() < 1e-12 && s.how.contains("ground truth"));
        // data: waits while moving, starts at rest
        let mut i = Initializer::new(InitMode::Data, Some(gt.clone()), cfg);
        assert!(i.try_init::<f64>(&moving, 1_000_000_000, false).is_none());
        assert!(i.try_init::<f64>(&moving, 1_900_000_000, false).is_none());
        assert!(i.last_refusal().unwrap().contains("moving"));
        let s = i.try_init::<f32>(&rest, 1_950_000_000, false).unwrap();
        assert!(
            s.how.contains("static") && s.how.contains("0.95 s after"),
            "{}",
            s.how
        );
        // data-or-gt: the ground truth after wait_s
        let mut i = Initializer::new(InitMode::DataOrGt, Some(gt), cfg);
        assert!(i.try_init::<f64>(&moving, 500_000_000, false).is_none());
        let s = i.try_init::<f64>(&moving, 1_600_000_000, false).unwrap();
        assert!(
            s.how.contains("ground truth") && s.how.contains("dynamic"),
            "{}",
            s.how
        );
        // VO: the identity
        let mut i = Initializer::new(InitMode::Data, None, cfg);
        let s = i.try_init::<f64>(&[], 7, true).unwrap();
        assert_eq!(s.state.t_w_i.t, Vector3::zeros());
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
