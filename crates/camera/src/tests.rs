//! Model-independent tests: Jacobians vs central finite differences (f32 and f64), round trips over
//! the whole image for real calibrations, validity (None, never NaN).

use crate::*;
use nalgebra::{DMatrix, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Real calibrations (the shared fixtures, values of /work/shared/data/calib): label, model, params,
/// width, height.
fn real_cams() -> Vec<(&'static str, CameraModelKind, Vec<f64>, u32, u32)> {
    shared_data::cameras::ALL
        .iter()
        .map(|c| {
            let kind = CameraModelKind::from_name(c.model).expect("fixture model name");
            (c.label, kind, c.params.to_vec(), c.width, c.height)
        })
        .collect()
}

/// Synthetic cameras that exercise other branches (α < ½, strong distortion with a fold, ξ > 0).
fn synthetic_cams() -> Vec<(&'static str, CameraModelKind, Vec<f64>, u32, u32)> {
    use CameraModelKind::*;
    vec![
        (
            "radtan-fold",
            PinholeRadtan,
            vec![400.0, 410.0, 320.0, 240.0, -0.45, 0.05, 0.001, -0.002],
            640,
            480,
        ),
        (
            "kb4-strong",
            KannalaBrandt4,
            vec![300.0, 300.0, 320.0, 320.0, 0.05, -0.02, 0.003, -0.0002],
            640,
            640,
        ),
        (
            "ds-low-alpha",
            DoubleSphere,
            vec![300.0, 300.0, 320.0, 240.0, 0.3, 0.4],
            640,
            480,
        ),
        (
            "eucm-low-alpha",
            Eucm,
            vec![350.0, 350.0, 320.0, 240.0, 0.35, 1.4],
            640,
            480,
        ),
    ]
}

fn all_cams() -> Vec<(&'static str, CameraModelKind, Vec<f64>, u32, u32)> {
    let mut v = real_cams();
    v.extend(synthetic_cams());
    v
}

fn v3<S: Scalar>(p: &Vector3<f64>) -> Vector3<S> {
    p.map(S::c)
}
fn v2<S: Scalar>(p: &Vector2<f64>) -> Vector2<S> {
    p.map(S::c)
}
fn to64<S: Scalar, const R: usize, const C: usize>(
    m: &nalgebra::SMatrix<S, R, C>,
) -> nalgebra::SMatrix<f64, R, C> {
    m.map(|x| x.f64())
}

/// Relative Jacobian tolerance: rounding of S, but never below the f64 finite-difference error.
fn jac_tol<S: Scalar>() -> f64 {
    (200.0 * S::EPSILON.f64()).max(1e-7)
}

/// max |a − b| / max(1, max |b|).
fn rel_err(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    (a - b).iter().fold(0.0f64, |m, v| m.max(v.abs())) / scale
}

/// Points in the camera's field of view: random pixels inside the image, unprojected in f64, at random depth.
fn sample_points(
    cam: &Camera<f64>,
    w: u32,
    h: u32,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let uv = Vector2::new(
            rng.random_range(0.0..w as f64),
            rng.random_range(0.0..h as f64),
        );
        if let Some(b) = cam.unproject(&uv) {
            out.push(b * rng.random_range(0.3..20.0));
        }
    }
    out
}

fn fd_project_point(cam: &Camera<f64>, p: &Vector3<f64>) -> Option<DMatrix<f64>> {
    let h = 3e-5 * p.norm();
    let mut j = DMatrix::zeros(2, 3);
    for k in 0..3 {
        let mut e = Vector3::zeros();
        e[k] = h;
        let d = (cam.project(&(p + e))? - cam.project(&(p - e))?) / (2.0 * h);
        j.set_column(k, &d);
    }
    Some(j)
}

fn fd_project_intrinsics(cam: &Camera<f64>, p: &Vector3<f64>) -> Option<DMatrix<f64>> {
    let n = cam.n_params();
    let par = cam.params();
    let mut j = DMatrix::zeros(2, n);
    for k in 0..n {
        let h = 1e-5 * par[k].abs().max(1.0);
        let (mut cp, mut cm) = (cam.clone(), cam.clone());
        let (mut pp, mut pm) = (par.clone(), par.clone());
        pp[k] += h;
        pm[k] -= h;
        cp.set_params(&pp);
        cm.set_params(&pm);
        let d = (cp.project(p)? - cm.project(p)?) / (2.0 * h);
        j.set_column(k, &d);
    }
    Some(j)
}

fn fd_unproject(cam: &Camera<f64>, uv: &Vector2<f64>) -> Option<DMatrix<f64>> {
    let h = 1e-4;
    let mut j = DMatrix::zeros(3, 2);
    for k in 0..2 {
        let mut e = Vector2::zeros();
        e[k] = h;
        let d = (cam.unproject(&(uv + e))? - cam.unproject(&(uv - e))?) / (2.0 * h);
        j.set_column(k, &d);
    }
    Some(j)
}

fn check_project_jacobians<S: Scalar>() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let tol = jac_tol::<S>();
    for (label, kind, par, w, h) in all_cams() {
        let cam_s: Camera<S> = Camera::from_params(kind, &par).unwrap();
        // Reference in f64 with exactly the parameters S holds.
        let cam_r: Camera<f64> = cam_s.cast();
        let mut worst = (0.0f64, 0.0f64);
        let mut checked = 0usize;
        for p in sample_points(&cam_r, w, h, 300, &mut rng) {
            let ps: Vector3<S> = v3(&p);
            let pr = ps.map(|x| x.f64());
            let (uv, jp, ji) = cam_s
                .project_with_jacobians(&ps)
                .unwrap_or_else(|| panic!("{label}: {p:?}"));
            // Same value as project().
            assert_eq!(cam_s.project(&ps), Some(uv), "{label}");
            let Some(fp) = fd_project_point(&cam_r, &pr) else {
                continue;
            };
            let fi = fd_project_intrinsics(&cam_r, &pr).unwrap();
            let jp = DMatrix::from_iterator(2, 3, to64(&jp).iter().copied());
            let ji = ji.map(|x| x.f64());
            let (ep, ei) = (rel_err(&jp, &fp), rel_err(&ji, &fi));
            worst = (worst.0.max(ep), worst.1.max(ei));
            checked += 1;
            assert!(
                ep < tol,
                "{label} {}: d uv/d p error {ep:.2e} > {tol:.1e} at {p:?}\n{jp}\n{fp}",
                S::NAME
            );
            assert!(
                ei < tol,
                "{label} {}: d uv/d intr error {ei:.2e} > {tol:.1e} at {p:?}\n{ji}\n{fi}",
                S::NAME
            );
        }
        println!(
            "{label} {}: worst rel. error d/dp {:.2e}, d/dintr {:.2e}",
            S::NAME,
            worst.0,
            worst.1
        );
        // Finite differences may step out of the domain only at its very edge.
        assert!(
            checked >= 270 && worst.0 > 0.0,
            "{label}: only {checked} of 300 points compared"
        );
    }
}

fn check_unproject_jacobian<S: Scalar>() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Unprojection inverts the distortion Jacobian; its rounding error grows with the condition
    // number, which gets large next to the fold of `radtan-fold`.
    let tol = 4.0 * jac_tol::<S>();
    for (label, kind, par, w, h) in all_cams() {
        let cam_s: Camera<S> = Camera::from_params(kind, &par).unwrap();
        let cam_r: Camera<f64> = cam_s.cast();
        let mut n = 0;
        while n < 300 {
            let uv = Vector2::new(
                rng.random_range(0.0..w as f64),
                rng.random_range(0.0..h as f64),
            );
            let uvs: Vector2<S> = v2(&uv);
            let uvr = uvs.map(|x| x.f64());
            let Some((b, j)) = cam_s.unproject_with_jacobian(&uvs) else {
                continue;
            };
            let Some(fj) = fd_unproject(&cam_r, &uvr) else {
                continue;
            };
            assert_eq!(cam_s.unproject(&uvs), Some(b), "{label}");
            assert!(
                (b.norm().f64() - 1.0).abs() < 10.0 * S::EPSILON.f64(),
                "{label}: bearing not unit"
            );
            let j = DMatrix::from_iterator(3, 2, to64(&j).iter().copied());
            // Scale: the Jacobian is ~1/f; compare relative to its own magnitude.
            let scale = fj.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let e = (&j - &fj).iter().fold(0.0f64, |m, v| m.max(v.abs())) / scale;
            assert!(
                e < tol,
                "{label} {}: d b/d uv error {e:.2e} at {uv:?}\n{j}\n{fj}",
                S::NAME
            );
            n += 1;
        }
    }
}

#[test]
fn project_jacobians_match_finite_differences_f64() {
    check_project_jacobians::<f64>();
}

#[test]
fn project_jacobians_match_finite_differences_f32() {
    check_project_jacobians::<f32>();
}

#[test]
fn unproject_jacobian_matches_finite_differences_f64() {
    check_unproject_jacobian::<f64>();
}

#[test]
fn unproject_jacobian_matches_finite_differences_f32() {
    check_unproject_jacobian::<f32>();
}

/// Every pixel of a grid over the image (step 4 px plus the borders) unprojects, and projects back
/// to itself; returns the number of pixels that were outside the model's domain.
fn grid_round_trip<S: Scalar>(cam: &Camera<S>, w: u32, h: u32, label: &str) -> usize {
    let tol_px = 200.0 * S::EPSILON.f64() * w.max(h) as f64;
    let (mut invalid, mut worst, mut n) = (0, 0.0f64, 0usize);
    let coords = |n: u32| (0..=n).step_by(4).chain([n - 1, n]).map(|v| v as f64 - 0.5);
    for v in coords(h) {
        for u in coords(w) {
            let uv: Vector2<S> = v2(&Vector2::new(u, v));
            let Some(b) = cam.unproject(&uv) else {
                invalid += 1;
                continue;
            };
            let back = cam
                .project(&b)
                .unwrap_or_else(|| panic!("{label}: bearing of ({u}, {v}) does not project"));
            let e = (back - uv).norm().f64();
            worst = worst.max(e);
            n += 1;
            assert!(
                e < tol_px,
                "{label} {}: pixel ({u}, {v}) comes back {e:.3e} px off",
                S::NAME
            );
            // Depth does not matter.
            let back2 = cam.project(&(b * S::c(7.5))).unwrap();
            assert!(
                (back2 - uv).norm().f64() < tol_px,
                "{label}: depth changes the pixel"
            );
        }
    }
    println!(
        "{label} {}: {n} pixels round-trip, worst {worst:.2e} px, {invalid} outside the domain",
        S::NAME
    );
    invalid
}

fn check_round_trips<S: Scalar>() {
    for (label, kind, par, w, h) in real_cams() {
        let cam: Camera<S> = Camera::from_params(kind, &par).unwrap();
        let invalid = grid_round_trip(&cam, w, h, label);
        // The whole image of every real calibration lies in its model's domain.
        assert_eq!(
            invalid,
            0,
            "{label} {}: {invalid} pixels outside the model domain",
            S::NAME
        );
    }
    for (label, kind, par, w, h) in synthetic_cams() {
        let cam: Camera<S> = Camera::from_params(kind, &par).unwrap();
        let invalid = grid_round_trip(&cam, w, h, label);
        // Only the folding radial-tangential model loses part of its image (beyond the fold),
        // and never the whole image: a model reporting every pixel invalid must fail here.
        let pixels = (w as usize / 4 + 3) * (h as usize / 4 + 3);
        if label == "radtan-fold" {
            assert!(
                invalid > 0 && invalid < pixels / 2,
                "{label} {}: {invalid} of {pixels} pixels outside the domain",
                S::NAME
            );
        } else {
            assert_eq!(invalid, 0, "{label} {}: pixels outside the domain", S::NAME);
        }
    }
    // Bearings: project then unproject recovers the direction.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (label, kind, par, w, h) in all_cams() {
        let cam64: Camera<f64> = Camera::from_params(kind, &par).unwrap();
        let cam: Camera<S> = Camera::from_params(kind, &par).unwrap();
        for p in sample_points(&cam64, w, h, 200, &mut rng) {
            let ps: Vector3<S> = v3(&p);
            let b = cam.unproject(&cam.project(&ps).unwrap()).unwrap();
            let e = (b - ps.normalize()).norm().f64();
            assert!(
                e < 1e3 * S::EPSILON.f64(),
                "{label} {}: bearing error {e:.2e}",
                S::NAME
            );
        }
    }
}

#[test]
fn unproject_project_round_trips_over_whole_image_f64() {
    check_round_trips::<f64>();
}

#[test]
fn unproject_project_round_trips_over_whole_image_f32() {
    check_round_trips::<f32>();
}

fn check_invalid<S: Scalar>() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for (label, kind, par, _, _) in all_cams() {
        let cam: Camera<S> = Camera::from_params(kind, &par).unwrap();
        // Behind the camera on the optical axis, the centre, non-finite input: never valid.
        for p in [
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(f64::NAN, 0.0, 1.0),
            Vector3::new(0.0, f64::INFINITY, 1.0),
        ] {
            let ps: Vector3<S> = v3(&p);
            assert_eq!(cam.project(&ps), None, "{label}: {p:?} must be invalid");
            assert!(cam.project_with_jacobians(&ps).is_none(), "{label}: {p:?}");
        }
        for uv in [
            Vector2::new(f64::NAN, 1.0),
            Vector2::new(1.0, f64::NEG_INFINITY),
        ] {
            assert!(
                cam.unproject_with_jacobian(&v2::<S>(&uv)).is_none(),
                "{label}"
            );
        }
        // Arbitrary points and pixels over huge ranges: None or finite, never NaN.
        for _ in 0..3000 {
            let s = 10f64.powi(rng.random_range(-30..30));
            let p = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ) * s;
            if let Some((uv, jp, ji)) = cam.project_with_jacobians(&v3::<S>(&p)) {
                assert!(
                    uv.iter()
                        .chain(jp.iter())
                        .chain(ji.iter())
                        .all(|v| v.finite()),
                    "{label}: {p:?}"
                );
            }
            if let Some(uv) = cam.project(&v3::<S>(&p)) {
                assert!(uv.iter().all(|v| v.finite()), "{label}");
            }
            let uv = Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * s;
            if let Some((b, j)) = cam.unproject_with_jacobian(&v2::<S>(&uv)) {
                assert!(
                    b.iter().chain(j.iter()).all(|v| v.finite()),
                    "{label}: {uv:?}"
                );
                assert!(
                    (b.norm().f64() - 1.0).abs() < 10.0 * S::EPSILON.f64(),
                    "{label}"
                );
            }
        }
    }
}

#[test]
fn invalid_inputs_give_none_never_nan() {
    check_invalid::<f64>();
    check_invalid::<f32>();
}

#[test]
fn behind_the_camera() {
    let cams: Vec<Camera<f64>> = real_cams()
        .into_iter()
        .map(|(_, k, p, _, _)| Camera::from_params(k, &p).unwrap())
        .collect();
    // Pinhole: anything with z ≤ 0.
    for p in [
        Vector3::new(0.1, 0.2, -1.0),
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, -1e-9),
    ] {
        assert_eq!(cams[0].project(&p), None);
    }
    // KB4 (TUM-VI, monotone to π) is a fisheye: 100° off axis is valid and unprojects back.
    let th = 100f64.to_radians();
    let p = Vector3::new(th.sin(), 0.0, th.cos());
    let uv = cams[2].project(&p).unwrap();
    assert!((cams[2].unproject(&uv).unwrap() - p).norm() < 1e-12);
    // A KB4 whose distortion folds at θ* is invalid past it.
    let kb: Camera<f64> = Camera::from_params(
        CameraModelKind::KannalaBrandt4,
        &[300.0, 300.0, 320.0, 240.0, -0.2, 0.0, 0.0, 0.0],
    )
    .unwrap();
    let tmax = 1.0 / 0.6f64.sqrt();
    let at = |t: f64| Vector3::new(t.sin(), 0.0, t.cos());
    assert!(kb.project(&at(tmax - 1e-6)).is_some());
    assert!(kb.project(&at(tmax + 1e-6)).is_none());
    // DS/EUCM: the domain boundary z = −w d (EuRoC EUCM: w = (1−α)/α in the scaled frame).
    let eucm = &cams[6];
    let (alpha, beta): (f64, f64) = (0.5903365915227143, 1.127468196965374);
    let w: f64 = (1.0 - alpha) / alpha;
    // Point (x, 0, z) with z = −w d, d = √(β x² + z²) → z/x = −w √β / √(1 − w²).
    let zx = -w * beta.sqrt() / (1.0 - w * w).sqrt();
    assert!(eucm.project(&Vector3::new(1.0, 0.0, zx * 0.999)).is_some());
    assert!(eucm.project(&Vector3::new(1.0, 0.0, zx * 1.001)).is_none());
    let ds = &cams[4];
    assert!(ds.project(&Vector3::new(0.0, 0.0, 1.0)).is_some());
    assert!(ds.project(&Vector3::new(0.05, 0.0, -1.0)).is_none());
}

#[test]
fn radtan_undistortion_reports_non_convergence() {
    // Folded radial map: pixels far past the fold have no undistorted preimage.
    let cam: Camera<f64> = Camera::from_params(
        CameraModelKind::PinholeRadtan,
        &[400.0, 400.0, 320.0, 240.0, -0.45, 0.05, 0.0, 0.0],
    )
    .unwrap();
    let Camera::PinholeRadtan(m) = &cam else {
        unreachable!()
    };
    let r2max = m.r2_max();
    assert!(r2max.is_finite());
    // The largest distorted radius is reached at r2_max; beyond it unproject must fail.
    let r = r2max.sqrt();
    let rd = r * (1.0 - 0.45 * r * r + 0.05 * r.powi(4));
    assert!(
        cam.unproject(&Vector2::new(320.0 + 400.0 * rd * 0.99, 240.0))
            .is_some()
    );
    assert!(
        cam.unproject(&Vector2::new(320.0 + 400.0 * rd * 1.01, 240.0))
            .is_none()
    );
    assert!(cam.project(&Vector3::new(r * 1.01, 0.0, 1.0)).is_none());
    assert!(cam.project(&Vector3::new(r * 0.99, 0.0, 1.0)).is_some());
}

#[test]
fn params_names_kinds_and_cast() {
    for (label, kind, par, _, _) in all_cams() {
        let cam: Camera<f64> = Camera::from_params(kind, &par).unwrap();
        assert_eq!(cam.params(), par, "{label}");
        assert_eq!(cam.kind(), kind);
        assert_eq!(CameraModelKind::from_name(cam.model_name()), Some(kind));
        assert_eq!(cam.n_params(), par.len());
        let c32: Camera<f32> = cam.cast();
        let back: Camera<f64> = c32.cast();
        for (a, b) in back.params().iter().zip(&par) {
            assert_eq!(*a, *b as f32 as f64);
        }
        let mut c = cam.clone();
        let mut p2 = par.clone();
        p2[2] += 1.0;
        c.set_params(&p2);
        assert_eq!(c.params(), p2);
    }
    assert_eq!(
        CameraModelKind::from_name("equidistant"),
        Some(CameraModelKind::KannalaBrandt4)
    );
    assert_eq!(
        CameraModelKind::from_name("radtan"),
        Some(CameraModelKind::PinholeRadtan)
    );
    assert_eq!(CameraModelKind::from_name("omni"), None);
    assert_eq!(CameraModelKind::from_name("fov"), None);
}

#[test]
fn bad_params_are_errors() {
    use CameraModelKind::*;
    let e = Camera::<f64>::from_params(PinholeRadtan, &[1.0; 7]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "camera model pinhole-radtan takes 8 parameters, got 7"
    );
    let e =
        Camera::<f64>::from_params(KannalaBrandt4, &[100.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .unwrap_err();
    assert!(e.to_string().contains("fy = -1"), "{e}");
    let e =
        Camera::<f64>::from_params(DoubleSphere, &[100.0, 100.0, 0.0, 0.0, 0.0, 1.5]).unwrap_err();
    assert!(e.to_string().contains("alpha"), "{e}");
    let e =
        Camera::<f64>::from_params(DoubleSphere, &[100.0, 100.0, 0.0, 0.0, 1.0, 0.5]).unwrap_err();
    assert!(e.to_string().contains("xi"), "{e}");
    let e = Camera::<f64>::from_params(Eucm, &[100.0, 100.0, 0.0, 0.0, 0.5, 0.0]).unwrap_err();
    assert!(e.to_string().contains("beta"), "{e}");
    let e = Camera::<f64>::from_params(Eucm, &[100.0, 100.0, f64::NAN, 0.0, 0.5, 1.0]).unwrap_err();
    assert!(
        e.to_string().contains("cx = NaN is invalid (not finite)"),
        "{e}"
    );
}

/// The monomorphized trait API gives the same numbers as the enum.
#[test]
fn trait_and_enum_agree() {
    let m = Eucm::<f64>::new(460.0, 459.0, 366.0, 249.0, 0.59, 1.13);
    let cam = Camera::Eucm(m);
    let p = Vector3::new(0.3, -0.2, 1.5);
    let (uv, jp, ji) = CameraModel::project_with_jacobians(&m, &p).unwrap();
    let (uv2, jp2, ji2) = cam.project_with_jacobians(&p).unwrap();
    assert_eq!(uv, uv2);
    assert_eq!(jp, jp2);
    assert_eq!(ji2.shape(), (2, 6));
    assert!(ji.iter().zip(ji2.iter()).all(|(a, b)| a == b));
    assert_eq!(
        <Eucm<f64> as CameraModel<f64, 6>>::KIND,
        CameraModelKind::Eucm
    );
}

fn check_stereographic<S: Scalar>() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let tol = jac_tol::<S>();
    for _ in 0..500 {
        // Directions away from the −z singularity (up to ~170° off axis), any norm.
        let th = rng.random_range(0.0..170f64.to_radians());
        let ph = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let p = Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
            * rng.random_range(0.1..10.0);
        let ps: Vector3<S> = v3(&p);
        let pr = ps.map(|x| x.f64());
        let (a, j) = stereographic_project_with_jacobian(&ps);
        assert_eq!(a, stereographic_project(&ps));
        let (b, jb) = stereographic_unproject_with_jacobian(&a);
        assert_eq!(b, stereographic_unproject(&a));
        // Identities: π⁻¹(π(p)) = p/‖p‖, unit norm.
        let eb = (b.map(|x| x.f64()) - pr.normalize()).norm();
        assert!(eb < 50.0 * S::EPSILON.f64(), "{} bearing {eb:.2e}", S::NAME);
        // FD in f64.
        let h = 1e-6 * pr.norm();
        let mut fj = DMatrix::zeros(2, 3);
        for k in 0..3 {
            let mut e = Vector3::zeros();
            e[k] = h;
            fj.set_column(
                k,
                &((stereographic_project(&(pr + e)) - stereographic_project(&(pr - e)))
                    / (2.0 * h)),
            );
        }
        let j = DMatrix::from_iterator(2, 3, to64(&j).iter().copied());
        let scale = fj.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(
            (&j - &fj).abs().max() / scale < tol,
            "{}: stereo project J\n{j}\n{fj}",
            S::NAME
        );
        let ar = a.map(|x| x.f64());
        let hu = 1e-6;
        let mut fu = DMatrix::zeros(3, 2);
        for k in 0..2 {
            let mut e = Vector2::zeros();
            e[k] = hu;
            fu.set_column(
                k,
                &((stereographic_unproject(&(ar + e)) - stereographic_unproject(&(ar - e)))
                    / (2.0 * hu)),
            );
        }
        let jb = DMatrix::from_iterator(3, 2, to64(&jb).iter().copied());
        let scale = fu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(
            (&jb - &fu).abs().max() / scale < tol,
            "{}: stereo unproject J\n{jb}\n{fu}",
            S::NAME
        );
        // π(π⁻¹(a)) = a.
        let a2 = stereographic_project(&b);
        assert!((a2 - a).norm().f64() < 50.0 * S::EPSILON.f64() * (1.0 + a.norm().f64()));
    }
}

#[test]
fn stereographic_identities_and_jacobians() {
    check_stereographic::<f64>();
    check_stereographic::<f32>();
}
