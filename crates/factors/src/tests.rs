//! Finite-difference checks of every factor Jacobian in f32 and f64, for all four camera
//! models, plus the structural properties (shared parameters, first-estimate Jacobians, gauge).

use crate::test_util::{cameras, extrinsics, fd_worst, fd_worst_h, plus, pose, step_tol};
use crate::*;
use camera::Camera;
use geometry::{SE3, SO3, Scalar};
use imu::{ImuNoise, NavState, Preintegration};
use measurement::ImuSample;
use nalgebra::{SMatrix, SVector, Vector2, Vector3};

type V<S, const N: usize> = SVector<S, N>;

/// Host and target IMU poses of the reprojection tests.
fn frames<S: Scalar>() -> (SE3<S>, SE3<S>) {
    (
        pose([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]),
        pose([1.2, 2.1, 0.45], [0.12, 0.18, -0.25]),
    )
}

/// World points 3–6.5 m in front of the host camera cam0, spread over the image.
fn points<S: Scalar>() -> Vec<Vector3<S>> {
    let (t_w_h, _) = frames::<S>();
    let (t_i_c0, _) = extrinsics::<S>();
    [[0.3, -0.2, 4.0], [-0.8, 0.5, 3.0], [1.2, 0.9, 6.5]]
        .iter()
        .map(|p| (t_w_h * t_i_c0).act(&Vector3::new(p[0], p[1], p[2]).map(S::c)))
        .collect()
}

/// Central-difference steps for the intrinsics: `h·max(1, |p|)` for the model's parameters,
/// zero (= must be a zero column) for the padding.
fn intr_steps<S: Scalar>(cam: &Camera<S>, h: f64) -> [f64; 8] {
    let p = cam.params();
    std::array::from_fn(|k| {
        if k < p.len() {
            h * p[k].f64().abs().max(1.0)
        } else {
            0.0
        }
    })
}

fn with_params<S: Scalar>(cam: &Camera<S>, d: &V<S, 8>) -> Camera<S> {
    let mut c = cam.clone();
    let p: Vec<S> = c
        .params()
        .iter()
        .enumerate()
        .map(|(k, &x)| x + d[k])
        .collect();
    c.set_params(&p);
    c
}

fn in_image<S: Scalar>(uv: &Vector2<S>, w: f64, h: f64) -> bool {
    let (u, v) = (uv.x.f64(), uv.y.f64());
    u > 20.0 && u < w - 20.0 && v > 20.0 && v < h - 20.0
}

#[test]
fn camera_fixed_jacobian_matches_dynamic() {
    for (name, cam, _, _) in cameras::<f64>() {
        for p in points::<f64>() {
            let p_c = Vector3::new(p.y - 2.0, p.z - 0.5, p.x);
            let (uv, jp, ji) = cam.project_with_jacobians(&p_c).unwrap();
            let (uv8, jp8, ji8) = cam.project_with_jacobians_fixed(&p_c).unwrap();
            assert_eq!((uv, jp), (uv8, jp8), "{name}");
            for c in 0..8 {
                for r in 0..2 {
                    let want = if c < cam.n_params() { ji[(r, c)] } else { 0.0 };
                    assert_eq!(ji8[(r, c)], want, "{name} ({r}, {c})");
                }
            }
        }
        assert!(
            cam.project_with_jacobians_fixed(&Vector3::new(0.0, 0.0, -1.0))
                .is_none()
        );
    }
}

/// All Jacobians of [`reproject_inv_dist_calib`], every model, three landmarks.
fn inv_dist_calib_worst<S: Scalar>() -> f64 {
    let (h, _) = step_tol::<S>();
    let (t_i_c0, t_i_c1) = extrinsics::<S>();
    let (t_w_h, t_w_t) = frames::<S>();
    let mut worst = 0.0f64;
    for (name, cam, w, hgt) in cameras::<S>() {
        for p_w in points::<S>() {
            let p_h = (t_w_h * t_i_c0).inverse().act(&p_w);
            let lm = InvDistLandmark::from_point(&p_h);
            let p_t = (t_w_t * t_i_c1).inverse().act(&p_w);
            let z = cam.project(&p_t).unwrap() + Vector2::new(S::c(1.5), S::c(-2.0));
            assert!(
                in_image(&(z - Vector2::new(S::c(1.5), S::c(-2.0))), w, hgt),
                "{name}"
            );
            let run = |lm: &InvDistLandmark<S>,
                       th: &SE3<S>,
                       tt: &SE3<S>,
                       eh: &SE3<S>,
                       et: &SE3<S>,
                       c: &Camera<S>| {
                reproject_inv_dist_calib(lm, th, tt, eh, et, c, &z, false)
                    .unwrap()
                    .base
                    .r
            };
            let a =
                reproject_inv_dist_calib(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &cam, &z, false)
                    .unwrap();
            let plain =
                reproject_inv_dist(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &cam, &z, false).unwrap();
            // two implementations of the same factor (the plain one goes through the
            // host–target pair): equal to rounding
            let close = |x: &[S], y: &[S]| {
                let d = x.iter().zip(y).map(|(p, q)| (p.f64() - q.f64()).abs());
                let m = y.iter().map(|q| q.f64().abs()).fold(1.0f64, f64::max);
                d.fold(0.0f64, f64::max) <= 1e3 * S::EPSILON.f64() * m
            };
            assert!(
                close(a.base.r.as_slice(), plain.r.as_slice())
                    && close(a.base.d_host.as_slice(), plain.d_host.as_slice())
                    && close(a.base.d_target.as_slice(), plain.d_target.as_slice())
                    && close(a.base.d_lm.as_slice(), plain.d_lm.as_slice())
                    && close(a.base.p_t.as_slice(), plain.p_t.as_slice()),
                "{name}: calib variant changes the base factor: {:?} vs {plain:?}",
                a.base
            );
            let e = [
                fd_worst_h(
                    |d: &V<S, 6>| run(&lm, &plus(&t_w_h, d), &t_w_t, &t_i_c0, &t_i_c1, &cam),
                    &a.base.d_host,
                    h,
                ),
                fd_worst_h(
                    |d: &V<S, 6>| run(&lm, &t_w_h, &plus(&t_w_t, d), &t_i_c0, &t_i_c1, &cam),
                    &a.base.d_target,
                    h,
                ),
                fd_worst_h(
                    |d: &V<S, 6>| run(&lm, &t_w_h, &t_w_t, &plus(&t_i_c0, d), &t_i_c1, &cam),
                    &a.d_extr_host,
                    h,
                ),
                fd_worst_h(
                    |d: &V<S, 6>| run(&lm, &t_w_h, &t_w_t, &t_i_c0, &plus(&t_i_c1, d), &cam),
                    &a.d_extr_target,
                    h,
                ),
                fd_worst(
                    |d: &V<S, 8>| run(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &with_params(&cam, d)),
                    &a.d_intr,
                    &intr_steps(&cam, h),
                ),
                fd_worst_h(
                    |d: &V<S, 3>| {
                        let l = InvDistLandmark {
                            dir: lm.dir + Vector2::new(d[0], d[1]),
                            inv_dist: lm.inv_dist + d[2],
                        };
                        run(&l, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &cam)
                    },
                    &a.base.d_lm,
                    h * 0.1,
                ),
            ];
            let e_max = e.iter().cloned().fold(0.0, f64::max);
            eprintln!(
                "{} inv-dist {name}: {:?}",
                S::NAME,
                e.map(|x| format!("{x:.1e}"))
            );
            worst = worst.max(e_max);
        }
    }
    worst
}

#[test]
fn inv_dist_calib_jacobians_f64() {
    let w = inv_dist_calib_worst::<f64>();
    eprintln!("f64 inv-dist worst {w:e}");
    assert!(w < step_tol::<f64>().1, "{w:e}");
}

#[test]
fn inv_dist_calib_jacobians_f32() {
    let w = inv_dist_calib_worst::<f32>();
    eprintln!("f32 inv-dist worst {w:e}");
    assert!(w < step_tol::<f32>().1, "{w:e}");
}

#[test]
fn inv_dist_calib_shared_camera_sums() {
    // cam0 observes its own landmark from another frame: one extrinsic parameter, so the
    // Jacobian of perturbing it everywhere is the sum of the host and target parts.
    let (t_i_c0, _) = extrinsics::<f64>();
    let (t_w_h, t_w_t) = frames::<f64>();
    for (name, cam, _, _) in cameras::<f64>() {
        let p_w = points::<f64>()[0];
        let lm = InvDistLandmark::from_point(&(t_w_h * t_i_c0).inverse().act(&p_w));
        let z = Vector2::new(300.0, 200.0);
        let a = reproject_inv_dist_calib(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c0, &cam, &z, false)
            .unwrap();
        let sum = a.d_extr_host + a.d_extr_target;
        let e = fd_worst_h(
            |d: &V<f64, 6>| {
                let e = plus(&t_i_c0, d);
                reproject_inv_dist(&lm, &t_w_h, &t_w_t, &e, &e, &cam, &z, false)
                    .unwrap()
                    .r
            },
            &sum,
            1e-6,
        );
        assert!(e < 1e-6, "{name}: {e:e}");
        assert!(
            sum.norm() > 1.0,
            "{name}: the shared extrinsics are observable across frames"
        );
        // same frame and same camera: the host observation does not see its extrinsics
        let s = reproject_inv_dist_calib(&lm, &t_w_h, &t_w_h, &t_i_c0, &t_i_c0, &cam, &z, true)
            .unwrap();
        let sum = s.d_extr_host + s.d_extr_target;
        assert!(sum.norm() < 1e-9 * s.d_extr_host.norm(), "{name}: {sum}");
    }
}

/// All Jacobians of [`reproject_global`], every model, three landmarks.
fn global_worst<S: Scalar>() -> f64 {
    let (h, _) = step_tol::<S>();
    let (_, t_i_c) = extrinsics::<S>();
    let (_, t_w_i) = frames::<S>();
    let mut worst = 0.0f64;
    for (name, cam, w, hgt) in cameras::<S>() {
        for p_w in points::<S>() {
            let uv = cam.project(&(t_w_i * t_i_c).inverse().act(&p_w)).unwrap();
            assert!(in_image(&uv, w, hgt), "{name}: {uv}");
            let z = uv + Vector2::new(S::c(-0.7), S::c(2.5));
            let run = |p: &Vector3<S>, t: &SE3<S>, e: &SE3<S>, c: &Camera<S>| {
                reproject_global(p, t, e, c, &z).unwrap().r
            };
            let a = reproject_global(&p_w, &t_w_i, &t_i_c, &cam, &z).unwrap();
            assert!((a.p_c - (t_w_i * t_i_c).inverse().act(&p_w)).norm().f64() < 1e-5);
            assert!(((a.r + z) - uv).norm().f64() < 1e-3);
            let e = [
                fd_worst_h(
                    |d: &V<S, 6>| run(&p_w, &plus(&t_w_i, d), &t_i_c, &cam),
                    &a.d_pose,
                    h,
                ),
                fd_worst_h(
                    |d: &V<S, 3>| run(&(p_w + d), &t_w_i, &t_i_c, &cam),
                    &a.d_point,
                    h,
                ),
                fd_worst_h(
                    |d: &V<S, 6>| run(&p_w, &t_w_i, &plus(&t_i_c, d), &cam),
                    &a.d_extr,
                    h,
                ),
                fd_worst(
                    |d: &V<S, 8>| run(&p_w, &t_w_i, &t_i_c, &with_params(&cam, d)),
                    &a.d_intr,
                    &intr_steps(&cam, h),
                ),
            ];
            eprintln!(
                "{} global {name}: {:?}",
                S::NAME,
                e.map(|x| format!("{x:.1e}"))
            );
            worst = worst.max(e.iter().cloned().fold(0.0, f64::max));
        }
    }
    worst
}

#[test]
fn global_jacobians_f64() {
    let w = global_worst::<f64>();
    eprintln!("f64 global worst {w:e}");
    assert!(w < step_tol::<f64>().1, "{w:e}");
}

#[test]
fn global_jacobians_f32() {
    let w = global_worst::<f32>();
    eprintln!("f32 global worst {w:e}");
    assert!(w < step_tol::<f32>().1, "{w:e}");
}

#[test]
fn global_agrees_with_inv_dist() {
    // the same world point through both parametrizations: same residual, and the landmark
    // Jacobians are related by the chain rule through p_w(a, ρ)
    let (t_i_c0, t_i_c1) = extrinsics::<f64>();
    let (t_w_h, t_w_t) = frames::<f64>();
    for (name, cam, _, _) in cameras::<f64>() {
        let p_w = points::<f64>()[1];
        let lm = InvDistLandmark::from_point(&(t_w_h * t_i_c0).inverse().act(&p_w));
        let z = Vector2::new(310.0, 190.0);
        let a = reproject_inv_dist_calib(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &cam, &z, false)
            .unwrap();
        let g = reproject_global(&p_w, &t_w_t, &t_i_c1, &cam, &z).unwrap();
        assert!((a.base.r - g.r).norm() < 1e-9, "{name}");
        assert!(
            (a.d_extr_target - g.d_extr).norm() < 1e-9 * g.d_extr.norm(),
            "{name}"
        );
        assert!(
            (a.d_intr - g.d_intr).norm() < 1e-9 * g.d_intr.norm(),
            "{name}"
        );
        // the target pose Jacobian is ρ-scaled only in homogeneous form: pixels agree
        assert!(
            (a.base.d_target - g.d_pose).norm() < 1e-9 * g.d_pose.norm(),
            "{name}"
        );
    }
}

/// Constant velocity and body rate: `p(t) = p0 + v·t`, `R(t) = R0·exp(ω·t)`.
struct Motion<S: Scalar> {
    t0: SE3<S>,
    v: Vector3<S>,
    w: Vector3<S>,
}

impl<S: Scalar> Motion<S> {
    fn new(t0: SE3<S>) -> Self {
        Self {
            t0,
            v: Vector3::new(0.8, -0.4, 0.3).map(S::c),
            w: Vector3::new(0.3, -0.5, 0.9).map(S::c),
        }
    }
    fn at(&self, t: S) -> SE3<S> {
        SE3::new(self.t0.r * SO3::exp(&(self.w * t)), self.t0.t + self.v * t)
    }
}

/// ∂r/∂t_d of the global and inverse-distance factors against re-evaluating the poses at the
/// shifted IMU time.
fn time_offset_worst<S: Scalar>(wrong_sign: bool) -> f64 {
    let (h, _) = step_tol::<S>();
    let (t_i_c0, t_i_c1) = extrinsics::<S>();
    let (t_w_h, t_w_t) = frames::<S>();
    let (mh, mt) = (Motion::new(t_w_h), Motion::new(t_w_t));
    let (t_h, t_t, t_d) = (S::c(0.05), S::c(0.1), S::c(0.004));
    let w_sign = if wrong_sign { -S::one() } else { S::one() };
    let mut worst = 0.0f64;
    for (name, cam, _, _) in cameras::<S>() {
        let p_w = points::<S>()[0];
        let z = Vector2::new(S::c(300.0), S::c(200.0));
        // global landmark seen at camera time t_t
        let pose_t = mt.at(t_t + t_d);
        let g = reproject_global(&p_w, &pose_t, &t_i_c1, &cam, &z).unwrap();
        let ana = time_offset_jacobian(&g.d_pose, &pose_t.r, &mt.v, &(mt.w * w_sign));
        let e_g = fd_worst_h(
            |d: &V<S, 1>| {
                reproject_global(&p_w, &mt.at(t_t + t_d + d[0]), &t_i_c1, &cam, &z)
                    .unwrap()
                    .r
            },
            &ana,
            h,
        );
        // inverse-distance landmark: host and target both shift with the one t_d
        let pose_h = mh.at(t_h + t_d);
        let lm = InvDistLandmark::from_point(&(pose_h * t_i_c0).inverse().act(&p_w));
        let a =
            reproject_inv_dist(&lm, &pose_h, &pose_t, &t_i_c0, &t_i_c1, &cam, &z, false).unwrap();
        let ana = time_offset_jacobian(&a.d_host, &pose_h.r, &mh.v, &(mh.w * w_sign))
            + time_offset_jacobian(&a.d_target, &pose_t.r, &mt.v, &(mt.w * w_sign));
        let e_i = fd_worst_h(
            |d: &V<S, 1>| {
                let (ph, pt) = (mh.at(t_h + t_d + d[0]), mt.at(t_t + t_d + d[0]));
                reproject_inv_dist(&lm, &ph, &pt, &t_i_c0, &t_i_c1, &cam, &z, false)
                    .unwrap()
                    .r
            },
            &ana,
            h,
        );
        if !wrong_sign {
            eprintln!(
                "{} time offset {name}: global {e_g:.1e}, inv-dist {e_i:.1e}",
                S::NAME
            );
        }
        worst = worst.max(e_g).max(e_i);
    }
    worst
}

#[test]
fn time_offset_f64() {
    let w = time_offset_worst::<f64>(false);
    eprintln!("f64 time offset worst {w:e}");
    assert!(w < step_tol::<f64>().1, "{w:e}");
}

#[test]
fn time_offset_f32() {
    let w = time_offset_worst::<f32>(false);
    eprintln!("f32 time offset worst {w:e}");
    assert!(w < step_tol::<f32>().1, "{w:e}");
}

// ---------------------------------------------------------------- IMU factor

const T0: i64 = 50_000_000;
const T1: i64 = 450_000_000;

/// EuRoC-like noise densities (sensor.yaml).
fn noise() -> ImuNoise {
    ImuNoise {
        gyro_noise_density: 1.6968e-4,
        gyro_random_walk: 1.9393e-5,
        accel_noise_density: 2.0e-3,
        accel_random_walk: 3.0e-3,
    }
}

/// 200 Hz samples of a smoothly varying rate and specific force over [0, 0.5] s.
fn imu_samples() -> Vec<ImuSample> {
    (0..=100)
        .map(|k| {
            let t = k as f64 * 0.005;
            ImuSample {
                t_ns: k * 5_000_000,
                gyro: Vector3::new(0.3 * (2.0 * t).sin(), -0.2 * (3.0 * t).cos(), 0.5 + 0.1 * t),
                accel: Vector3::new(0.5 * t.sin(), 0.2, 9.81 + 0.3 * (2.0 * t).cos()),
            }
        })
        .collect()
}

/// A preintegration and two states near its prediction, with biases off the linearization
/// point (so the bias-correction Jacobians are exercised).
fn imu_setup<S: Scalar>() -> (Preintegration<S>, NavState<S>, NavState<S>) {
    let bg_lin = Vector3::new(0.01, -0.005, 0.002).map(S::c);
    let ba_lin = Vector3::new(0.05, 0.02, -0.03).map(S::c);
    let pre = Preintegration::integrate(&imu_samples(), T0, T1, bg_lin, ba_lin, &noise()).unwrap();
    let s_i = NavState {
        t_ns: T0,
        t_w_i: pose([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]),
        vel_w: Vector3::new(1.0, 0.5, 0.1).map(S::c),
        bias_gyro: Vector3::new(0.012, -0.003, 0.001).map(S::c),
        bias_accel: Vector3::new(0.04, 0.025, -0.02).map(S::c),
    };
    let g = imu::gravity_w::<S>();
    let dj = V::<S, 15>::from_fn(|k, _| S::c(0.004 * ((k * 7 % 11) as f64 - 5.0) / 5.0));
    let mut s_j = pre.predict(&s_i, &g).boxplus(&dj);
    s_j.t_ns = T1;
    (pre, s_i, s_j)
}

fn imu_worst<S: Scalar>() -> f64 {
    let (h, _) = step_tol::<S>();
    let (pre, s_i, s_j) = imu_setup::<S>();
    let (n, g) = (noise(), imu::gravity_w::<S>());
    let f = imu_factor(&pre, &n, &g, &s_i, &s_j, &s_i, &s_j).unwrap();
    let e_i = fd_worst_h(
        |d: &V<S, 15>| {
            imu_factor(&pre, &n, &g, &s_i.boxplus(d), &s_j, &s_i, &s_j)
                .unwrap()
                .r
        },
        &f.d_i,
        h,
    );
    let e_j = fd_worst_h(
        |d: &V<S, 15>| {
            imu_factor(&pre, &n, &g, &s_i, &s_j.boxplus(d), &s_i, &s_j)
                .unwrap()
                .r
        },
        &f.d_j,
        h,
    );
    eprintln!("{} imu factor: d_i {e_i:.1e}, d_j {e_j:.1e}", S::NAME);
    e_i.max(e_j)
}

#[test]
fn imu_factor_jacobians_f64() {
    let w = imu_worst::<f64>();
    assert!(w < step_tol::<f64>().1, "{w:e}");
}

#[test]
fn imu_factor_jacobians_f32() {
    let w = imu_worst::<f32>();
    assert!(w < step_tol::<f32>().1, "{w:e}");
}

#[test]
fn imu_factor_rows_and_first_estimates() {
    let (pre, s_i, s_j) = imu_setup::<f64>();
    let (n, g) = (noise(), imu::gravity_w::<f64>());
    let cur = imu_factor(&pre, &n, &g, &s_i, &s_j, &s_i, &s_j).unwrap();
    // rows: L·r9 then the weighted bias walk over the preintegration's Δt
    let l = pre.sqrt_info().unwrap();
    let r9 = pre.residual(&s_i, &s_j, &g);
    assert!((cur.r.fixed_rows::<9>(0) - l * r9).norm() < 1e-12 * cur.r.norm());
    let dt = pre.dt();
    let wg = 1.0 / (n.gyro_random_walk * dt.sqrt());
    let wa = 1.0 / (n.accel_random_walk * dt.sqrt());
    let rb = (s_j.bias_gyro - s_i.bias_gyro) * wg;
    assert!((cur.r.fixed_rows::<3>(9) - rb).norm() < 1e-9);
    assert_eq!(cur.d_j[(14, 14)], wa);
    assert_eq!(cur.d_i[(9, 9)], -wg);
    // the bias rows use the interval of `pre`, whatever the states' stamps say
    let odd = NavState {
        t_ns: T1 + 7_000_000,
        ..s_j
    };
    assert_eq!(
        imu_factor(&pre, &n, &g, &s_i, &odd, &s_i, &odd).unwrap().r,
        cur.r
    );
    // first-estimate Jacobians: residual at cur, Jacobians at lin
    let d = V::<f64, 15>::from_fn(|k, _| 0.03 * ((k % 5) as f64 - 2.0));
    let (lin_i, lin_j) = (s_i.boxplus(&d), s_j.boxplus(&(-d)));
    let fej = imu_factor(&pre, &n, &g, &s_i, &s_j, &lin_i, &lin_j).unwrap();
    let at_lin = imu_factor(&pre, &n, &g, &lin_i, &lin_j, &lin_i, &lin_j).unwrap();
    assert_eq!(fej.r, cur.r);
    assert_eq!((fej.d_i, fej.d_j), (at_lin.d_i, at_lin.d_j));
    assert!((fej.d_i - cur.d_i).norm() > 1e-3 * cur.d_i.norm());
    // with a cached sqrt-info the result is identical
    let cached = imu_factor_with_sqrt_info(&pre, &l, &n, &g, &s_i, &s_j, &lin_i, &lin_j).unwrap();
    assert_eq!(cached, fej);
    // invalid noise is an error, not a NaN
    let bad = ImuNoise {
        gyro_random_walk: 0.0,
        ..n
    };
    assert!(imu_factor(&pre, &bad, &g, &s_i, &s_j, &s_i, &s_j).is_err());
}

// ---------------------------------------------------------------- priors

fn priors_worst<S: Scalar>() -> f64 {
    let (h, _) = step_tol::<S>();
    let t0 = pose::<S>([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]);
    let t = pose::<S>([1.4, 1.7, 0.6], [0.3, -0.1, 0.4]);
    let pp = PosePrior::from_sigmas(t0, 0.1, 0.05);
    let e_pose = fd_worst_h(
        |d: &V<S, 6>| pp.linearize(&plus(&t, d)).r,
        &pp.linearize(&t).d,
        h,
    );
    let py = PosYawPrior::from_sigmas(t0, 0.1, 0.05);
    let e_yaw = fd_worst_h(
        |d: &V<S, 6>| py.linearize(&plus(&t, d)).r,
        &py.linearize(&t).d,
        h,
    );
    let bp = BiasPrior::from_sigmas(
        Vector3::new(0.01, 0.0, -0.01).map(S::c),
        Vector3::new(0.1, 0.0, 0.05).map(S::c),
        0.01,
        0.1,
    );
    let s = NavState {
        bias_gyro: Vector3::new(0.02, -0.01, 0.0).map(S::c),
        bias_accel: Vector3::new(0.0, 0.2, 0.1).map(S::c),
        ..NavState::identity(0)
    };
    let e_bias = fd_worst_h(
        |d: &V<S, 6>| {
            let mut x = V::<S, 15>::zeros();
            x.fixed_rows_mut::<6>(9).copy_from(d);
            bp.linearize(&s.boxplus(&x)).r
        },
        &bp.linearize(&s).d,
        h,
    );
    eprintln!(
        "{} priors: pose {e_pose:.1e}, pos+yaw {e_yaw:.1e}, bias {e_bias:.1e}",
        S::NAME
    );
    e_pose.max(e_yaw).max(e_bias)
}

#[test]
fn prior_jacobians_f64() {
    let w = priors_worst::<f64>();
    assert!(w < step_tol::<f64>().1, "{w:e}");
}

#[test]
fn prior_jacobians_f32() {
    let w = priors_worst::<f32>();
    assert!(w < step_tol::<f32>().1, "{w:e}");
}

#[test]
fn prior_residual_values() {
    let t0 = pose::<f64>([1.0, 2.0, 0.5], [0.1, 0.2, -0.3]);
    let py = PosYawPrior::from_sigmas(t0, 0.5, 0.1);
    // a pure rotation about world z by θ is a yaw error θ, position error none
    let yawed = SE3::new(SO3::exp(&Vector3::new(0.0, 0.0, 0.2)) * t0.r, t0.t);
    let r = py.linearize(&yawed).r;
    assert!(
        (r - SVector::<f64, 4>::new(0.0, 0.0, 0.0, 0.2 / 0.1)).norm() < 1e-12,
        "{r}"
    );
    // roll about world x does not count as yaw
    let rolled = SE3::new(SO3::exp(&Vector3::new(0.2, 0.0, 0.0)) * t0.r, t0.t);
    assert!(py.linearize(&rolled).r.norm() < 1e-12);
    // the yaw row's Jacobian at the mean is the world z axis
    let d = py.linearize(&t0).d;
    let want = SMatrix::<f64, 4, 6>::from_row_slice(&[
        2.0, 0.0, 0.0, 0.0, 0.0, 0.0, //
        0.0, 2.0, 0.0, 0.0, 0.0, 0.0, //
        0.0, 0.0, 2.0, 0.0, 0.0, 0.0, //
        0.0, 0.0, 0.0, 0.0, 0.0, 10.0,
    ]);
    assert!((d - want).norm() < 1e-12, "{d}");
    let pp = PosePrior::from_sigmas(t0, 0.5, 0.1);
    let moved = SE3::new(t0.r, t0.t + Vector3::new(0.1, 0.0, -0.2));
    let r = pp.linearize(&moved).r;
    assert!((r - SVector::<f64, 6>::new(0.2, 0.0, -0.4, 0.0, 0.0, 0.0)).norm() < 1e-12);
}

// ---------------------------------------------------------------- the checks can fail

#[test]
fn fd_checks_catch_a_wrong_sign() {
    let (h, tol) = step_tol::<f64>();
    // global: one rotation column negated
    let (_, t_i_c) = extrinsics::<f64>();
    let (_, t_w_i) = frames::<f64>();
    for (name, cam, _, _) in cameras::<f64>() {
        let p_w = points::<f64>()[0];
        let z = Vector2::new(300.0, 200.0);
        let mut a = reproject_global(&p_w, &t_w_i, &t_i_c, &cam, &z).unwrap();
        a.d_extr.set_column(4, &(-a.d_extr.column(4)));
        let e = fd_worst_h(
            |d: &V<f64, 6>| {
                reproject_global(&p_w, &t_w_i, &plus(&t_i_c, d), &cam, &z)
                    .unwrap()
                    .r
            },
            &a.d_extr,
            h,
        );
        assert!(
            e > 100.0 * tol,
            "{name}: a negated column went unnoticed ({e:e})"
        );
    }
    // time offset with the body rate negated
    assert!(time_offset_worst::<f64>(true) > 100.0 * tol);
    // IMU: rotation column of state i negated
    let (pre, s_i, s_j) = imu_setup::<f64>();
    let (n, g) = (noise(), imu::gravity_w::<f64>());
    let mut f = imu_factor(&pre, &n, &g, &s_i, &s_j, &s_i, &s_j).unwrap();
    f.d_i.set_column(3, &(-f.d_i.column(3)));
    let e = fd_worst_h(
        |d: &V<f64, 15>| {
            imu_factor(&pre, &n, &g, &s_i.boxplus(d), &s_j, &s_i, &s_j)
                .unwrap()
                .r
        },
        &f.d_i,
        h,
    );
    assert!(e > 100.0 * tol, "{e:e}");
}

/// The factors are invalid exactly when the camera model is (a point behind the camera: a
/// pinhole rejects it, a fisheye model may still image it).
#[test]
fn validity_follows_the_camera_model() {
    let (t_i_c0, t_i_c1) = extrinsics::<f64>();
    let (t_w_h, t_w_t) = frames::<f64>();
    let z = Vector2::new(300.0, 200.0);
    for (name, cam, _, _) in cameras::<f64>() {
        for p_c in [Vector3::new(0.1, 0.2, -4.0), Vector3::new(2.0, 0.5, -1.0)] {
            let p_w = (t_w_t * t_i_c1).act(&p_c);
            let valid = cam.project(&p_c).is_some();
            if cam.kind() == camera::CameraModelKind::PinholeRadtan {
                assert!(!valid);
            }
            let g = reproject_global(&p_w, &t_w_t, &t_i_c1, &cam, &z);
            assert_eq!(g.is_some(), valid, "{name}");
            let lm = InvDistLandmark::from_point(&(t_w_h * t_i_c0).inverse().act(&p_w));
            let r =
                reproject_inv_dist_calib(&lm, &t_w_h, &t_w_t, &t_i_c0, &t_i_c1, &cam, &z, false);
            assert_eq!(r.is_some(), valid, "{name}");
            if let Some(r) = r {
                assert!(r.d_intr.iter().all(|x| x.is_finite()));
            }
        }
    }
}
