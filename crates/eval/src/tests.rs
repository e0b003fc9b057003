//! Tests: the OpenVINS/Basalt reference summaries, alignment recovery, degenerate input,
//! evo's association semantics, metric identities, plots, and agreement with evo itself.

use super::*;
use crate::align::{align_pos_yaw, umeyama};
use crate::metrics::{Stats, frame_pairs, segment_pairs};
use geometry::SO3;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use trajectory::{StampedPose, read_euroc, read_tum, read_tum_with_cov6};

/// `../shared/data`; `None` (skip) or a failure as in [`shared_data::root`].
#[track_caller]
fn shared() -> Option<PathBuf> {
    shared_data::root()
}

// ---------------------------------------------------------------- reference summaries

/// The token after `key` in `line`, without trailing punctuation.
fn token_after<'a>(line: &'a str, key: &str) -> &'a str {
    let i = line
        .find(key)
        .unwrap_or_else(|| panic!("'{key}' not in '{line}'"))
        + key.len();
    line[i..]
        .split_whitespace()
        .next()
        .unwrap()
        .trim_end_matches([',', ';', ')'])
}

/// Asserts that `v` printed with the token's number of decimals is the token.
fn same_digits(what: &str, v: f64, token: &str) {
    let dec = token.split_once('.').map_or(0, |(_, f)| f.len());
    let ours = format!("{v:.dec$}");
    assert_eq!(ours, token, "{what}: ours {v} vs printed {token}");
    eprintln!("{what:<48} ours {ours:>8} printed {token:>8}");
}

fn line_with<'a>(text: &'a str, prefix: &str) -> &'a str {
    text.lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no line starting with '{prefix}'"))
}

fn opts(align: AlignMode) -> EvalOptions {
    EvalOptions {
        align,
        rpe_deltas: vec![],
        rpe_lengths: Some(vec![]),
        ..EvalOptions::default()
    }
}

/// Checks every accuracy figure of one summary block against our evaluation.
fn check_block(name: &str, block: &str, gt: &Trajectory, est: &Trajectory) {
    let modes = [
        ("no alignment (estimator started at GT):", AlignMode::None),
        ("SE3 alignment (Umeyama, no scale):", AlignMode::Se3),
        (
            "posyaw alignment (4-DoF, yaw + transl.):",
            AlignMode::PosYaw,
        ),
    ];
    for (prefix, mode) in modes {
        let l = line_with(block, prefix);
        let ev = evaluate(gt, est, &opts(mode)).unwrap();
        let a = ev.report.ate.as_ref().unwrap();
        assert_eq!(
            a.n,
            est.len(),
            "{name}: every update has a GT row at its stamp"
        );
        same_digits(
            &format!("{name} {mode} ori RMSE [deg]"),
            a.rmse_deg,
            token_after(l, "orientation RMSE"),
        );
        same_digits(
            &format!("{name} {mode} pos RMSE [m]"),
            a.rmse_m,
            token_after(l, "position RMSE"),
        );
        if mode == AlignMode::None {
            let l = line_with(block, "no alignment: final error");
            same_digits(
                &format!("{name} final ori [deg]"),
                a.final_deg,
                token_after(l, "final error orientation"),
            );
            same_digits(
                &format!("{name} final pos [m]"),
                a.final_m,
                token_after(l, "/ position"),
            );
            same_digits(
                &format!("{name} max ori [deg]"),
                a.max_deg,
                token_after(l, "max orientation"),
            );
            same_digits(
                &format!("{name} max pos [m]"),
                a.max_m,
                token_after(l, "max position"),
            );
            if est.cov.is_some() {
                let l = line_with(block, "NEES (no alignment");
                let n = ev.report.nees.as_ref().unwrap();
                assert_eq!((n.n, n.skipped), (est.len(), 0));
                let (ori, pos) = l.split_once("position mean").unwrap();
                same_digits(
                    &format!("{name} NEES ori mean"),
                    n.ori,
                    token_after(ori, "orientation mean"),
                );
                same_digits(
                    &format!("{name} NEES ori median"),
                    n.ori_median,
                    token_after(ori, "(median"),
                );
                same_digits(
                    &format!("{name} NEES pos mean"),
                    n.pos,
                    token_after(l, "position mean"),
                );
                same_digits(
                    &format!("{name} NEES pos median"),
                    n.pos_median,
                    token_after(pos, "(median"),
                );
            }
        }
        if mode == AlignMode::Se3
            && let Some(l) = block.lines().find(|l| l.starts_with("SE3 alignment: max"))
        {
            same_digits(
                &format!("{name} SE3 max ori [deg]"),
                a.max_deg,
                token_after(l, "max orientation"),
            );
            same_digits(
                &format!("{name} SE3 max pos [m]"),
                a.max_m,
                token_after(l, "max position"),
            );
            if l.contains("alignment rotation") {
                let deg = ev.series.alignment.r.log().norm().to_degrees();
                same_digits(
                    &format!("{name} SE3 alignment rotation [deg]"),
                    deg,
                    token_after(l, "alignment rotation"),
                );
            }
        }
    }
}

#[test]
fn reproduces_openvins_summaries() {
    let Some(s) = shared() else { return };
    for (stream, meas) in [
        ("udel_gore_mono", "udel_gore_mono"),
        ("udel_gore_stereo", "udel_gore_stereo"),
        ("udel_gore_mono_perturbed", "udel_gore_mono"),
        ("tumvi_room1_stereo", "tumvi_room1_stereo"),
    ] {
        let d = s.join("streams").join(stream);
        let gt = read_euroc(
            &s.join("streams")
                .join(meas)
                .join("state_groundtruth_estimate0/data.csv"),
        )
        .unwrap();
        let est = read_tum_with_cov6(
            &d.join("openvins/traj_estimate.txt"),
            &d.join("openvins/traj_estimate_cov.txt"),
        )
        .unwrap();
        let summary = std::fs::read_to_string(d.join("openvins/summary.txt")).unwrap();
        check_block(stream, &summary, &gt, &est);
    }
}

#[test]
fn reproduces_basalt_summary() {
    let Some(s) = shared() else { return };
    let d = s.join("streams/udel_gore_stereo");
    let gt = read_euroc(&d.join("state_groundtruth_estimate0/data.csv")).unwrap();
    let summary = std::fs::read_to_string(d.join("basalt/summary.txt")).unwrap();
    let i64 = summary.find("f64 (traj_estimate_f64.txt").unwrap();
    let i32 = summary.find("f32 (traj_estimate_f32.txt").unwrap();
    let end = summary.find("OpenVINS on the same stream").unwrap();
    for (name, file, block) in [
        ("basalt f64", "traj_estimate_f64.txt", &summary[i64..i32]),
        ("basalt f32", "traj_estimate_f32.txt", &summary[i32..end]),
    ] {
        let est = read_tum(&d.join("basalt").join(file)).unwrap();
        check_block(name, block, &gt, &est);
    }
}

// ---------------------------------------------------------------- alignment

fn random_points(n: usize, seed: u64) -> Vec<Vector3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            Vector3::new(
                rng.random_range(-20.0..20.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-2.0..2.0),
            )
        })
        .collect()
}

fn random_poses(n: usize, seed: u64) -> Vec<SE3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    random_points(n, seed)
        .into_iter()
        .map(|p| {
            let w = Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            SE3::new(SO3::exp(&w), p)
        })
        .collect()
}

fn known_sim(yaw_only: bool, s: f64) -> Similarity<f64> {
    let w = if yaw_only {
        Vector3::new(0.0, 0.0, 2.5)
    } else {
        Vector3::new(0.4, -1.1, 2.0)
    };
    Similarity {
        r: SO3::exp(&w),
        t: Vector3::new(3.0, -7.5, 1.25),
        s,
    }
}

fn inverse(a: &Similarity<f64>) -> Similarity<f64> {
    let ri = a.r.inverse();
    Similarity {
        r: ri,
        t: -ri.act(&a.t) / a.s,
        s: 1.0 / a.s,
    }
}

fn assert_sim_eq(a: &Similarity<f64>, b: &Similarity<f64>, tol: f64) {
    let dr = (a.r.inverse() * b.r).log().norm();
    assert!(dr < tol, "rotation off by {dr}");
    assert!((a.t - b.t).norm() < tol, "translation {} vs {}", a.t, b.t);
    assert!((a.s - b.s).abs() < tol, "scale {} vs {}", a.s, b.s);
}

#[test]
fn alignment_recovers_known_transforms_f64() {
    let gt = random_poses(50, 7);
    for (mode, truth) in [
        (AlignMode::Se3, known_sim(false, 1.0)),
        (AlignMode::Sim3, known_sim(false, 0.37)),
        (AlignMode::PosYaw, known_sim(true, 1.0)),
    ] {
        // est = A⁻¹(gt), so aligning est onto gt must give A.
        let inv = inverse(&truth);
        let est: Vec<_> = gt.iter().map(|p| inv.apply_pose(p)).collect();
        let got = align(mode, &gt, &est, None).unwrap();
        assert_sim_eq(&got, &truth, 1e-9);
        // Aligned poses coincide with the ground truth (positions and orientations).
        for (g, e) in gt.iter().zip(&est) {
            let a = got.apply_pose(e);
            assert!((a.t - g.t).norm() < 1e-9 && (a.r.inverse() * g.r).log().norm() < 1e-9);
        }
        // Single-pose variants (ov_eval, align_first = 1) recover SE3 and yaw from one pose.
        if mode != AlignMode::Sim3 {
            assert_sim_eq(&align(mode, &gt, &est, Some(1)).unwrap(), &truth, 1e-9);
        }
        // Aligning on the first 10 poses gives the same transform for noise-free data.
        assert_sim_eq(&align(mode, &gt, &est, Some(10)).unwrap(), &truth, 1e-9);
    }
}

#[test]
fn alignment_recovers_known_transforms_f32() {
    let gt: Vec<Vector3<f32>> = random_points(50, 8)
        .iter()
        .map(|p| p.cast::<f32>())
        .collect();
    let truth = known_sim(false, 1.7);
    let inv = inverse(&truth);
    let est: Vec<Vector3<f32>> = random_points(50, 8)
        .iter()
        .map(|p| inv.apply_point(p).cast::<f32>())
        .collect();
    let got = umeyama(&gt, &est, true).unwrap();
    let got64 = Similarity {
        r: got.r.cast::<f64>(),
        t: got.t.cast::<f64>(),
        s: f64::from(got.s),
    };
    // f32 inputs carry ~1e-7 relative rounding; the 40 m extent scales it to ~1e-5 m.
    assert_sim_eq(&got64, &truth, 1e-4);
    let yaw = known_sim(true, 1.0);
    let inv = inverse(&yaw);
    let est: Vec<Vector3<f32>> = random_points(50, 8)
        .iter()
        .map(|p| inv.apply_point(p).cast::<f32>())
        .collect();
    let got = align_pos_yaw(&gt, &est).unwrap();
    let got64 = Similarity {
        r: got.r.cast::<f64>(),
        t: got.t.cast::<f64>(),
        s: 1.0,
    };
    assert_sim_eq(&got64, &yaw, 1e-4);
}

fn cost(sim: &Similarity<f64>, m: &[Vector3<f64>], d: &[Vector3<f64>]) -> f64 {
    m.iter()
        .zip(d)
        .map(|(m, d)| (m - sim.apply_point(d)).norm_squared())
        .sum()
}

#[test]
fn alignment_is_the_least_squares_optimum_with_noise() {
    let m = random_points(40, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let inv = inverse(&known_sim(false, 1.3));
    let d: Vec<_> = m
        .iter()
        .map(|p| {
            inv.apply_point(p)
                + Vector3::new(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                )
        })
        .collect();
    for (with_scale, yaw_only) in [(false, false), (true, false), (false, true)] {
        let best = if yaw_only {
            align_pos_yaw(&m, &d).unwrap()
        } else {
            umeyama(&m, &d, with_scale).unwrap()
        };
        let c0 = cost(&best, &m, &d);
        // Every small perturbation within the model's degrees of freedom increases the cost.
        for k in 0..7 {
            for sign in [-1.0, 1.0] {
                let h = 1e-4 * sign;
                let mut p = best;
                match k {
                    0..=2 => {
                        if yaw_only && k < 2 {
                            continue;
                        }
                        let mut w = Vector3::zeros();
                        w[k] = h;
                        p.r = SO3::exp(&w) * p.r;
                    }
                    3..=5 => p.t[k - 3] += h,
                    _ => {
                        if !with_scale {
                            continue;
                        }
                        p.s += h;
                    }
                }
                assert!(
                    cost(&p, &m, &d) > c0,
                    "perturbation {k} {sign} lowers the cost"
                );
            }
        }
    }
}

#[test]
fn degenerate_input_is_a_clear_error() {
    let gt = random_poses(10, 11);
    let e = align(AlignMode::Se3, &gt[..2], &gt[..2], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least 3"), "{e}");
    let line: Vec<_> = (0..10)
        .map(|k| SE3::new(SO3::identity(), Vector3::new(k as f64, 2.0 * k as f64, 0.5)))
        .collect();
    for mode in [AlignMode::Se3, AlignMode::Sim3] {
        let e = align(mode, &line, &line, None).unwrap_err().to_string();
        assert!(e.contains("collinear"), "{e}");
    }
    // The same in f32, on a line whose points round off it: the rank test scales with the
    // precision instead of accepting an arbitrary rotation about the line.
    let line32: Vec<Vector3<f32>> = (0..10)
        .map(|k| Vector3::new(0.3, 0.7, 0.1) * (k as f32 * 1.37) + Vector3::new(10.1, -3.3, 0.7))
        .collect();
    for scale in [false, true] {
        let e = umeyama(&line32, &line32, scale).unwrap_err().to_string();
        assert!(e.contains("collinear"), "{e}");
    }
    // Collinear but not vertical still determines yaw + translation.
    assert!(align(AlignMode::PosYaw, &line, &line, None).is_ok());
    let vertical: Vec<_> = (0..10)
        .map(|k| SE3::new(SO3::identity(), Vector3::new(1.0, 2.0, k as f64)))
        .collect();
    let e = align(AlignMode::PosYaw, &vertical, &vertical, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("horizontal"), "{e}");
    let e = align(AlignMode::Sim3, &gt, &gt, Some(1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least 3"), "{e}");

    let traj = |t: &[i64]| {
        Trajectory::from_poses(
            t.iter()
                .map(|&t_ns| StampedPose {
                    t_ns,
                    pose: SE3::identity(),
                })
                .collect(),
        )
    };
    let e = evaluate(
        &traj(&[0, 100_000_000]),
        &traj(&[0, 100_000_000]),
        &EvalOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("at least 3"), "{e}");
    let e = evaluate(
        &traj(&[0, 1, 2]),
        &traj(&[5_000_000_000, 6_000_000_000]),
        &EvalOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no matching time stamps"), "{e}");
    // Identical poses: no NaN anywhere, a degenerate-alignment error for se3.
    let same = traj(&[0, 100_000_000, 200_000_000, 300_000_000]);
    let e = evaluate(&same, &same, &opts(AlignMode::Se3))
        .unwrap_err()
        .to_string();
    assert!(e.contains("degenerate"), "{e}");
    let ok = evaluate(&same, &same, &opts(AlignMode::None)).unwrap();
    assert_eq!(ok.report.ate.unwrap().rmse_m, 0.0);
}

// ---------------------------------------------------------------- association

#[test]
fn association_follows_evo() {
    let ms = 1_000_000;
    // Estimate shorter: each estimate stamp takes its nearest GT stamp within 10 ms.
    let gt = [0, 100 * ms, 200 * ms, 300 * ms];
    let est = [5 * ms, 111 * ms, 290 * ms];
    let p = associate(&gt, &est, 10 * ms, 0).unwrap();
    assert_eq!((p.est, p.gt), (vec![0, 2], vec![0, 3]));
    // The tolerance is inclusive; ties go to the earlier stamp.
    let p = associate(&[0, 20 * ms, 40 * ms], &[10 * ms, 30 * ms], 10 * ms, 0).unwrap();
    assert_eq!((p.est, p.gt), (vec![0, 1], vec![0, 1]));
    // Estimate longer: iterate the GT; an estimate pose may be matched twice.
    let p = associate(&[0, 4 * ms], &[2 * ms, 50 * ms, 60 * ms], 10 * ms, 0).unwrap();
    assert_eq!((p.est, p.gt), (vec![0, 0], vec![0, 1]));
    // Offset added to the estimate, in both branches.
    let p = associate(&gt, &[95 * ms, 195 * ms], 10 * ms, 100 * ms).unwrap();
    assert_eq!((p.est, p.gt), (vec![0, 1], vec![2, 3]));
    let p = associate(
        &[0, 100 * ms],
        &[-200 * ms, -100 * ms, 0, 50 * ms],
        1,
        100 * ms,
    )
    .unwrap();
    assert_eq!((p.est, p.gt), (vec![1, 2], vec![0, 1]));
    assert!(associate(&gt, &[500 * ms], 10 * ms, 0).is_err());
}

// ---------------------------------------------------------------- metrics

#[test]
fn stats_match_numpy_definitions() {
    let s = Stats::of(&[3.0, 1.0, 4.0, 1.0, 5.0, 9.0]);
    assert_eq!(
        (s.n, s.median, s.min, s.max, s.sse),
        (6, 3.5, 1.0, 9.0, 133.0)
    );
    assert!((s.mean - 23.0 / 6.0).abs() < 1e-15);
    assert!((s.rmse - (133.0f64 / 6.0).sqrt()).abs() < 1e-15);
    let var = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0]
        .iter()
        .map(|v: &f64| (v - 23.0 / 6.0).powi(2))
        .sum::<f64>()
        / 6.0;
    assert!((s.std - var.sqrt()).abs() < 1e-15);
    assert_eq!(Stats::of(&[2.0, 7.0, 1.0]).median, 2.0);
}

#[test]
fn rpe_pairs_and_errors() {
    assert_eq!(frame_pairs(7, 3), vec![(0, 3), (3, 6)]);
    assert_eq!(frame_pairs(3, 1), vec![(0, 1), (1, 2)]);
    // A straight line, 1 m per pose: segments of 5 m end 5 poses later; ov_eval's 0.5 m tolerance.
    let line: Vec<_> = (0..20)
        .map(|k| SE3::new(SO3::identity(), Vector3::new(k as f64, 0.0, 0.0)))
        .collect();
    let p = segment_pairs(&line, 5.0, 0.5);
    assert_eq!(p.len(), 15);
    assert!(p.iter().all(|&(i, j)| j == i + 5));
    // Halfway between two poses (error 0.5, not < 0.5): no segment.
    assert!(segment_pairs(&line, 4.5, 0.5).is_empty());
    // Standing still (a plateau): the first pose of the plateau is taken.
    let mut stop = line.clone();
    stop.insert(10, stop[9]);
    let p = segment_pairs(&stop, 9.0, 0.5);
    assert_eq!(p[0], (0, 9));
    // A constant body-frame drift of 1 cm per metre gives a 1 cm RPE per 1-frame pair.
    let est: Vec<_> = line.iter().map(|q| SE3::new(q.r, q.t * 1.01)).collect();
    let (t, r) = metrics::relative_error(&line, &est, 3, 4);
    assert!((t - 0.01).abs() < 1e-12 && r == 0.0);
}

/// Poses 50 ms apart.
fn stamped(v: &[SE3<f64>]) -> Vec<StampedPose> {
    v.iter()
        .enumerate()
        .map(|(k, &pose)| StampedPose {
            t_ns: k as i64 * 50_000_000,
            pose,
        })
        .collect()
}

#[test]
fn nees_of_known_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let gt = random_poses(200, 13);
    let (so, sp) = (0.01, 0.2);
    let mut est = Vec::new();
    let mut cov = Vec::new();
    let mut want = (0.0, 0.0);
    for g in &gt {
        let eo = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ) * so;
        let ep = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ) * sp;
        // R_gt = R_est Exp(e_R)  ⇒  R_est = R_gt Exp(−e_R); p_gt − p_est = e_p.
        est.push(SE3::new(g.r * SO3::exp(&-eo), g.t - ep));
        let d = |s: f64| [[s * s, 0.0, 0.0], [0.0, s * s, 0.0], [0.0, 0.0, s * s]];
        cov.push((d(so), d(sp)));
        want.0 += eo.norm_squared() / (so * so);
        want.1 += ep.norm_squared() / (sp * sp);
    }
    let n = gt.len() as f64;
    let g = Trajectory::from_poses(stamped(&gt));
    let e = Trajectory {
        poses: stamped(&est),
        cov: Some(cov),
    };
    let ev = evaluate(&g, &e, &opts(AlignMode::None)).unwrap();
    let r = ev.report.nees.unwrap();
    assert!(
        (r.ori - want.0 / n).abs() < 1e-9 * want.0,
        "{} vs {}",
        r.ori,
        want.0 / n
    );
    assert!(
        (r.pos - want.1 / n).abs() < 1e-9 * want.1,
        "{} vs {}",
        r.pos,
        want.1 / n
    );
    // A covariance that is not positive definite is skipped and counted, not a NaN mean.
    let mut bad = e.clone();
    bad.cov.as_mut().unwrap()[3].1[1][1] = -1.0;
    let r = evaluate(&g, &bad, &opts(AlignMode::None))
        .unwrap()
        .report
        .nees
        .unwrap();
    assert_eq!((r.n, r.skipped), (199, 1));
    assert!(r.pos.is_finite());
}

/// NEES with anisotropic, correlated covariances (eigenvalues spread 1e4, random axes) and
/// errors drawn from them in the ov_eval frames: orientation in the body frame
/// (R_gt = R_est Exp(e_R)), position in the world frame. NEES is then exactly the mean of
/// zᵀz for the standard normal draws z; the same errors injected in the world frame for the
/// orientation (a frame mix-up) give another value, so the frame convention is what is tested.
#[test]
fn nees_with_anisotropic_covariances_in_the_ov_eval_frames() {
    use nalgebra::Matrix3;
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let gt = random_poses(300, 32);
    let gauss3 = |r: &mut ChaCha8Rng| {
        // Box–Muller
        Vector3::from_fn(|_, _| {
            let (u, v): (f64, f64) = (r.random_range(1e-12..1.0), r.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        })
    };
    let spd = |r: &mut ChaCha8Rng, s: f64| {
        let q = SO3::exp(&(Vector3::new(r.random(), r.random(), r.random()) * 3.0)).matrix();
        let d = Matrix3::from_diagonal(&Vector3::new(s * s, s * s * 1e-2, s * s * 1e-4));
        q * d * q.transpose()
    };
    let arr = |m: &Matrix3<f64>| -> [[f64; 3]; 3] {
        std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
    };
    let (mut est, mut est_world, mut cov) = (Vec::new(), Vec::new(), Vec::new());
    let mut want = (0.0, 0.0);
    for g in &gt {
        let (co, cp) = (spd(&mut rng, 0.05), spd(&mut rng, 0.3));
        let (zo, zp) = (gauss3(&mut rng), gauss3(&mut rng));
        let eo = co.cholesky().unwrap().l() * zo;
        let ep = cp.cholesky().unwrap().l() * zp;
        est.push(SE3::new(g.r * SO3::exp(&-eo), g.t - ep));
        est_world.push(SE3::new(SO3::exp(&-eo) * g.r, g.t - ep));
        cov.push((arr(&co), arr(&cp)));
        want.0 += zo.norm_squared();
        want.1 += zp.norm_squared();
    }
    let n = gt.len() as f64;
    let (want_o, want_p) = (want.0 / n, want.1 / n);
    let g = Trajectory::from_poses(stamped(&gt));
    let nees_of = |poses: &[SE3<f64>]| {
        let e = Trajectory {
            poses: stamped(poses),
            cov: Some(cov.clone()),
        };
        evaluate(&g, &e, &opts(AlignMode::None))
            .unwrap()
            .report
            .nees
            .unwrap()
    };
    let r = nees_of(&est);
    assert!(
        (r.ori - want_o).abs() < 1e-6 * want_o && (r.pos - want_p).abs() < 1e-6 * want_p,
        "NEES ori {} (want {want_o}), pos {} (want {want_p})",
        r.ori,
        r.pos
    );
    // three degrees of freedom each: the draws themselves are χ²(3)
    assert!((want_o - 3.0).abs() < 0.6 && (want_p - 3.0).abs() < 0.6);
    let w = nees_of(&est_world);
    assert!(
        (w.ori - want_o).abs() > 0.5 * want_o,
        "a world-frame orientation error should not give the body-frame NEES: {} vs {want_o}",
        w.ori
    );
    assert!((w.pos - want_p).abs() < 1e-6 * want_p);
}

/// A helix of `n` poses 0.1 s apart.
fn helix(n: usize) -> Trajectory {
    Trajectory::from_poses(
        (0..n)
            .map(|k| {
                let a = k as f64 * 0.3;
                StampedPose {
                    t_ns: k as i64 * 100_000_000,
                    pose: SE3::new(
                        SO3::exp(&Vector3::new(0.0, 0.0, a)),
                        Vector3::new(a.cos(), a.sin(), 0.1 * k as f64),
                    ),
                }
            })
            .collect(),
    )
}

#[test]
fn figures_that_cannot_be_computed_are_errors() {
    let gt = helix(20);
    let ok = evaluate(&gt, &gt, &EvalOptions::default()).unwrap();
    assert!(ok.warnings.is_empty(), "{:?}", ok.warnings);
    // An estimate at 1e300: finite input, non-finite figures.
    let mut far = gt.clone();
    for p in &mut far.poses[5..] {
        p.pose.t.x = 1e300;
    }
    for align in [AlignMode::None, AlignMode::Se3, AlignMode::PosYaw] {
        let o = EvalOptions {
            align,
            ..EvalOptions::default()
        };
        let e = evaluate(&gt, &far, &o).unwrap_err().to_string();
        assert!(
            e.contains("not finite") || e.contains("degenerate"),
            "{align:?}: {e}"
        );
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    // Covariances given but none positive definite: the NEES is an error, not "0 over 0".
    let zero = Trajectory {
        poses: gt.poses.clone(),
        cov: Some(vec![([[0.0; 3]; 3], [[0.0; 3]; 3]); gt.len()]),
    };
    let e = evaluate(&gt, &zero, &EvalOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("NEES cannot be computed"), "{e}");
    assert!(
        e.contains("no covariance of the 20 associated poses was positive definite"),
        "{e}"
    );
    // One usable covariance is enough.
    let mut one = zero.clone();
    let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    one.cov.as_mut().unwrap()[7] = (eye, eye);
    let n = evaluate(&gt, &one, &EvalOptions::default())
        .unwrap()
        .report
        .nees
        .unwrap();
    assert_eq!((n.n, n.skipped), (1, 19));
}

#[test]
fn rpe_deltas_beyond_the_sequence_warn_or_fail() {
    let gt = helix(20);
    let some = EvalOptions {
        rpe_deltas: vec![1, 19, 20, 50],
        ..EvalOptions::default()
    };
    let ev = evaluate(&gt, &gt, &some).unwrap();
    let frames: Vec<usize> = ev
        .report
        .rpe
        .unwrap()
        .frames
        .iter()
        .map(|f| f.delta)
        .collect();
    assert_eq!(frames, vec![1, 19]);
    assert_eq!(ev.warnings.len(), 2, "{:?}", ev.warnings);
    assert!(
        ev.warnings[0].contains("RPE frame delta 20 is beyond the sequence of 20 associated poses"),
        "{:?}",
        ev.warnings
    );
    assert!(ev.warnings[1].contains("delta 50"), "{:?}", ev.warnings);
    let all = EvalOptions {
        rpe_deltas: vec![20, 50],
        ..EvalOptions::default()
    };
    let e = evaluate(&gt, &gt, &all).unwrap_err().to_string();
    assert!(
        e.contains("RPE frame deltas 20,50 are all beyond the sequence of 20 associated poses"),
        "{e}"
    );
    assert!(e.contains("largest usable delta 19"), "{e}");
}

// ---------------------------------------------------------------- plots and report

fn synthetic(seed: u64) -> (Trajectory, Trajectory) {
    // A smooth loop at 20 Hz for 30 s; the estimate drifts and is yawed and shifted.
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut gt, mut est, mut cov) = (Vec::new(), Vec::new(), Vec::new());
    let off = known_sim(true, 1.0);
    for k in 0..600 {
        let t = k as f64 * 0.05;
        let p = Vector3::new(
            5.0 * (0.2 * t).cos(),
            3.0 * (0.2 * t).sin(),
            1.0 + 0.3 * (0.5 * t).sin(),
        );
        let r = SO3::exp(&Vector3::new(0.1 * (0.3 * t).sin(), 0.05, 0.2 * t));
        let g = SE3::new(r, p);
        let drift = Vector3::new(0.002 * t, -0.001 * t, 0.0005 * t)
            + Vector3::new(
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
                rng.random_range(-0.01..0.01),
            );
        let noisy = SE3::new(
            r * SO3::exp(&Vector3::new(rng.random_range(-0.002..0.002), 0.001, 0.0)),
            p + drift,
        );
        let t_ns = 1_000_000_000_000 + k * 50_000_000;
        gt.push(StampedPose { t_ns, pose: g });
        est.push(StampedPose {
            t_ns: t_ns + rng.random_range(-3_000_000..3_000_000),
            pose: inverse(&off).apply_pose(&noisy),
        });
        let s = 1e-4 * (1.0 + t);
        cov.push((
            [[1e-5, 0.0, 0.0], [0.0, 1e-5, 0.0], [0.0, 0.0, 2e-5]],
            [[s, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, s]],
        ));
    }
    (
        Trajectory::from_poses(gt),
        Trajectory {
            poses: est,
            cov: Some(cov),
        },
    )
}

#[test]
fn plots_and_report_are_written() {
    let (gt, est) = synthetic(14);
    let opt = EvalOptions {
        rpe_deltas: vec![1, 10],
        ..EvalOptions::default()
    };
    let ev = evaluate(&gt, &est, &opt).unwrap();
    let a = ev.report.ate.as_ref().unwrap();
    assert_eq!(a.align, AlignMode::PosYaw);
    assert!(a.rmse_m < 0.1, "{}", a.rmse_m);
    // The yaw/translation offset applied to the estimate is recovered.
    assert!((ev.series.alignment.r.log()[2] - 2.5).abs() < 0.01);
    let json: serde_json::Value = serde_json::from_str(&ev.report.to_json()).unwrap();
    for key in ["align", "rmse_m", "rmse_deg", "mean_m", "median_m", "max_m"] {
        assert!(
            json["ate"][key].is_number() || json["ate"][key].is_string(),
            "ate.{key}"
        );
    }
    assert!(json["nees"]["ori"].is_number() && json["nees"]["pos"].is_number());
    assert_eq!(json["rpe"]["frames"].as_array().unwrap().len(), 2);
    assert!(!json["rpe"]["segments"].as_array().unwrap().is_empty());
    // serde_json's default float parser may differ in the last bit: compare to 1e-15.
    let back: Report = serde_json::from_value(json).unwrap();
    let (b, a) = (back.ate.unwrap(), ev.report.ate.as_ref().unwrap());
    assert!((b.rmse_m - a.rmse_m).abs() <= 1e-15 * a.rmse_m && b.n == a.n && b.align == a.align);
    assert_eq!(back.nees.unwrap().n, 600);
    let table = ev.report.table();
    assert!(
        table.contains("ATE, align posyaw") && table.contains("NEES"),
        "{table}"
    );

    let dir = tempfile::tempdir().unwrap();
    let files = plot::write_plots(&ev, dir.path()).unwrap();
    assert_eq!(files.len(), 6);
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        assert!(
            bytes.len() > 10_000,
            "{} is only {} bytes",
            f.display(),
            bytes.len()
        );
        if f.extension().is_some_and(|e| e == "png") {
            assert_eq!(&bytes[1..4], b"PNG");
        } else {
            let s = String::from_utf8(bytes).unwrap();
            assert!(s.contains("<svg") && s.contains("time [s]") || s.contains("x [m]"));
        }
    }
    if let Ok(keep) = std::env::var("ROOTVIO_KEEP_PLOTS") {
        for f in &files {
            let _ = std::fs::copy(f, Path::new(&keep).join(f.file_name().unwrap()));
        }
    }
}

// ---------------------------------------------------------------- evo agreement

fn which(cmd: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(cmd))
        .find(|p| p.is_file())
}

/// Runs an evo command with `--save_results` and returns its `stats.json`.
fn evo_stats(dir: &Path, name: &str, args: &[&str]) -> serde_json::Value {
    let zip = dir.join(format!("{name}.zip"));
    let out = std::process::Command::new(args[0])
        .args(&args[1..])
        .arg("--save_results")
        .arg(&zip)
        .arg("--silent")
        .arg("--no_warnings")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py = "import sys, zipfile; sys.stdout.write(zipfile.ZipFile(sys.argv[1]).read('stats.json').decode())";
    let out = std::process::Command::new("python3")
        .args(["-c", py])
        .arg(&zip)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn assert_evo(what: &str, ours: &Stats, evo: &serde_json::Value) {
    for (k, v) in [
        ("rmse", ours.rmse),
        ("mean", ours.mean),
        ("median", ours.median),
        ("std", ours.std),
        ("min", ours.min),
        ("max", ours.max),
        ("sse", ours.sse),
    ] {
        let e = evo[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}: evo has no {k}"));
        let rel = (v - e).abs() / e.abs().max(1e-300);
        assert!(
            rel < 1e-6 || (v - e).abs() < 1e-12,
            "{what} {k}: ours {v} evo {e} (rel {rel:.1e})"
        );
    }
    eprintln!(
        "{what:<28} rmse ours {:.9} evo {:.9}",
        ours.rmse,
        evo["rmse"].as_f64().unwrap()
    );
}

#[test]
fn agrees_with_evo() {
    if which("evo_ape").is_none() || which("evo_rpe").is_none() || which("python3").is_none() {
        // CI installs evo and sets ROOTVIO_REQUIRE_EVO=1, so a failed install cannot pass silently.
        assert!(
            std::env::var_os("ROOTVIO_REQUIRE_EVO").is_none(),
            "ROOTVIO_REQUIRE_EVO is set but evo_ape/evo_rpe/python3 is not on PATH"
        );
        eprintln!("skipped: evo_ape not found");
        return;
    }
    let (gt, mut est) = synthetic(15);
    est.cov = None;
    // Thin the estimate (every 3rd pose) so that association is exercised in evo's short/long order.
    est.poses = est.poses.iter().step_by(3).copied().collect();
    let dir = tempfile::tempdir().unwrap();
    let (g, e) = (dir.path().join("gt.tum"), dir.path().join("est.tum"));
    trajectory::write_tum(&g, &gt).unwrap();
    trajectory::write_tum(&e, &est).unwrap();
    let gc = dir.path().join("gt.csv");
    trajectory::write_euroc(&gc, &gt).unwrap();
    let (gs, es) = (g.to_str().unwrap(), e.to_str().unwrap());
    let gcs = gc.to_str().unwrap();

    let jobs: Vec<(&str, Vec<&str>)> = vec![
        ("ape_se3", vec!["evo_ape", "tum", gs, es, "-a"]),
        ("ape_sim3", vec!["evo_ape", "tum", gs, es, "-as"]),
        (
            "ape_se3_deg",
            vec!["evo_ape", "tum", gs, es, "-a", "-r", "angle_deg"],
        ),
        (
            "ape_se3_first20",
            vec!["evo_ape", "tum", gs, es, "-a", "--n_to_align", "20"],
        ),
        ("ape_euroc", vec!["evo_ape", "euroc", gcs, es, "-a"]),
        (
            "rpe_d1",
            vec!["evo_rpe", "tum", gs, es, "-d", "1", "-u", "f"],
        ),
        (
            "rpe_d5_deg",
            vec![
                "evo_rpe",
                "tum",
                gs,
                es,
                "-d",
                "5",
                "-u",
                "f",
                "-r",
                "angle_deg",
            ],
        ),
    ];
    // The first evo run on a machine writes its settings file: run one alone, the rest in parallel.
    let first = evo_stats(dir.path(), jobs[0].0, &jobs[0].1);
    let stats: Vec<serde_json::Value> = std::thread::scope(|s| {
        let hs: Vec<_> = jobs[1..]
            .iter()
            .map(|(n, a)| s.spawn(|| evo_stats(dir.path(), n, a)))
            .collect();
        std::iter::once(first)
            .chain(hs.into_iter().map(|h| h.join().unwrap()))
            .collect()
    });
    let run = |align, first| {
        let o = EvalOptions {
            align,
            align_first: first,
            rpe_deltas: vec![1, 5],
            rpe_lengths: Some(vec![]),
            ..EvalOptions::default()
        };
        evaluate(&gt, &est, &o).unwrap()
    };
    let se3 = run(AlignMode::Se3, None);
    let ours = |ev: &Evaluation| {
        (
            Stats::of(&ev.series.pos_err_m),
            Stats::of(&ev.series.ori_err_deg),
        )
    };
    assert_eq!(se3.series.gt.len(), 200);
    assert_evo("ape -a trans_part", &ours(&se3).0, &stats[0]);
    assert_evo(
        "ape -as trans_part",
        &ours(&run(AlignMode::Sim3, None)).0,
        &stats[1],
    );
    assert_evo("ape -a angle_deg", &ours(&se3).1, &stats[2]);
    assert_evo(
        "ape -a --n_to_align 20",
        &ours(&run(AlignMode::Se3, Some(20))).0,
        &stats[3],
    );
    assert_evo("ape euroc csv -a", &ours(&se3).0, &stats[4]);
    let none = run(AlignMode::None, None);
    let rpe = none.report.rpe.as_ref().unwrap();
    assert_evo(
        "rpe -d 1 -u f trans_part",
        &rpe.frames[0].trans_m,
        &stats[5],
    );
    assert_evo("rpe -d 5 -u f angle_deg", &rpe.frames[1].rot_deg, &stats[6]);

    // KITTI files (no stamps): evo reads ours the same way.
    let (gk, ek) = (dir.path().join("gt.kitti"), dir.path().join("est.kitti"));
    let sub = |t: &Trajectory, idx: &[usize]| {
        Trajectory::from_poses(idx.iter().map(|&k| t.poses[k]).collect())
    };
    trajectory::write_kitti(&gk, &sub(&gt, &se3_pairs(&gt, &est).gt), None).unwrap();
    trajectory::write_kitti(&ek, &sub(&est, &se3_pairs(&gt, &est).est), None).unwrap();
    let kitti = evo_stats(
        dir.path(),
        "ape_kitti",
        &[
            "evo_ape",
            "kitti",
            gk.to_str().unwrap(),
            ek.to_str().unwrap(),
            "-a",
        ],
    );
    assert_evo("ape kitti -a", &ours(&se3).0, &kitti);
}

fn se3_pairs(gt: &Trajectory, est: &Trajectory) -> Pairs {
    let t = |t: &Trajectory| t.poses.iter().map(|p| p.t_ns).collect::<Vec<_>>();
    associate(&t(gt), &t(est), 10_000_000, 0).unwrap()
}

#[test]
fn the_file_evaluation_equals_the_in_memory_one_bit_for_bit() {
    let d = tempfile::tempdir().unwrap();
    let (gt, est) = synthetic(5);
    // the estimate at twice the ground truth's rate: ground truth is the shorter side, and
    // estimates are paired in its order (an estimate may be paired twice)
    let sparse_gt = Trajectory::from_poses(gt.poses.iter().step_by(2).cloned().collect());
    let no_cov = Trajectory::from_poses(est.poses.clone());
    let mut checked = 0;
    for (name, gt, est) in [
        ("cov", &gt, &est),
        ("tum", &gt, &no_cov),
        ("sparse-gt", &sparse_gt, &est),
    ] {
        let p = d.path().join(format!("{name}.txt"));
        trajectory::write_openvins(&p, est).unwrap();
        let back = trajectory::read_openvins(&p).unwrap();
        for align in [
            AlignMode::None,
            AlignMode::Se3,
            AlignMode::Sim3,
            AlignMode::PosYaw,
        ] {
            for first in [None, Some(1), Some(50)] {
                let opt = EvalOptions {
                    align,
                    align_first: first,
                    rpe_deltas: vec![1, 10, 100_000],
                    ..opts(align)
                };
                let mem = evaluate(gt, &back, &opt);
                let file = evaluate_file(gt, &p, &opt);
                match (mem, file) {
                    (Ok(m), Ok((r, w))) => {
                        // Debug prints every f64 exactly
                        assert_eq!(
                            format!("{:?}", m.report),
                            format!("{r:?}"),
                            "{name} {align}"
                        );
                        assert_eq!(m.warnings, w);
                        assert_eq!(m.report.nees.is_some(), est.cov.is_some());
                        checked += 1;
                    }
                    (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
                    (m, f) => panic!("{name} {align} {first:?}: {m:?} vs {f:?}"),
                }
            }
        }
    }
    assert!(checked >= 30, "{checked}");
}
