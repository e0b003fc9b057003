//! Trajectory alignment: Umeyama SE3 / Sim3 (as evo's `umeyama_alignment` and ov_eval), the
//! 4-DoF position + yaw alignment of ov_eval (`posyaw`), and ov_eval's single-pose variants.
//!
//! All solvers return the similarity `x ↦ s R x + t` that maps the *data* (estimate) frame
//! onto the *model* (ground-truth) frame, minimizing Σ |m_i − (s R d_i + t)|².

use crate::EvalError;
use geometry::{SE3, SO3, Scalar};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Which alignment to apply before computing absolute errors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlignMode {
    /// No alignment (estimator started at ground truth).
    None,
    /// Rotation + translation (Umeyama without scale; evo `-a`).
    Se3,
    /// Rotation + translation + scale (Umeyama; evo `-as`).
    Sim3,
    /// Yaw about world z + translation (4-DoF, gravity-aligned VIO; ov_eval `posyaw`).
    PosYaw,
}

impl std::fmt::Display for AlignMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            AlignMode::None => "none",
            AlignMode::Se3 => "se3",
            AlignMode::Sim3 => "sim3",
            AlignMode::PosYaw => "posyaw",
        })
    }
}

impl std::str::FromStr for AlignMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "none" => Ok(AlignMode::None),
            "se3" => Ok(AlignMode::Se3),
            "sim3" => Ok(AlignMode::Sim3),
            "posyaw" | "pos-yaw" | "4dof" => Ok(AlignMode::PosYaw),
            _ => Err(format!("unknown alignment '{s}' (none, se3, sim3, posyaw)")),
        }
    }
}

/// A similarity transform `x ↦ s R x + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity<S: Scalar> {
    /// Rotation R.
    pub r: SO3<S>,
    /// Translation t.
    pub t: Vector3<S>,
    /// Scale s (1 for SE3 / posyaw).
    pub s: S,
}

impl<S: Scalar> Similarity<S> {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            r: SO3::identity(),
            t: Vector3::zeros(),
            s: S::one(),
        }
    }

    /// Maps a point: s R x + t.
    pub fn apply_point(&self, x: &Vector3<S>) -> Vector3<S> {
        self.r.act(x) * self.s + self.t
    }

    /// Maps a pose T_w_b of the data frame into the model frame: (R R_wb, s R p + t).
    pub fn apply_pose(&self, p: &SE3<S>) -> SE3<S> {
        SE3::new(self.r * p.r, self.apply_point(&p.t))
    }
}

fn mean<S: Scalar>(n: usize, x: impl Fn(usize) -> Vector3<S>) -> Vector3<S> {
    (0..n).fold(Vector3::zeros(), |a, k| a + x(k)) / S::c(n as f64)
}

/// Cross-covariance H = (1/n) Σ (m_i − m̄)(d_i − d̄)ᵀ and the data variance (1/n) Σ |d_i − d̄|²
/// of the `n` points `model(i)`, `data(i)`.
fn moments<S: Scalar>(
    n: usize,
    model: impl Fn(usize) -> Vector3<S>,
    data: impl Fn(usize) -> Vector3<S>,
) -> (Vector3<S>, Vector3<S>, Matrix3<S>, S) {
    let (mm, md) = (mean(n, &model), mean(n, &data));
    let mut h = Matrix3::zeros();
    let mut var = S::zero();
    for k in 0..n {
        let (dm, dd) = (model(k) - mm, data(k) - md);
        h += dm * dd.transpose();
        var += dd.norm_squared();
    }
    let n = S::c(n as f64);
    (mm, md, h / n, var / n)
}

fn check_len<S>(model: &[S], data: &[S], need: usize) -> Result<(), EvalError> {
    assert_eq!(
        model.len(),
        data.len(),
        "alignment inputs of unequal length"
    );
    if model.len() < need {
        return Err(EvalError::TooFewPoses {
            n: model.len(),
            need,
            what: "alignment",
        });
    }
    Ok(())
}

/// Umeyama (1991) least-squares rotation, translation and (with `with_scale`) scale mapping
/// `data` onto `model`. Collinear or coincident points (rank of the cross-covariance < 2) are
/// an error, as in evo.
pub fn umeyama<S: Scalar>(
    model: &[Vector3<S>],
    data: &[Vector3<S>],
    with_scale: bool,
) -> Result<Similarity<S>, EvalError> {
    check_len(model, data, 3)?;
    umeyama_by(model.len(), |k| model[k], |k| data[k], with_scale)
}

/// [`umeyama`] of the `n` points `model(i)`, `data(i)` (n ≥ 3, checked by the caller).
fn umeyama_by<S: Scalar>(
    n: usize,
    model: impl Fn(usize) -> Vector3<S>,
    data: impl Fn(usize) -> Vector3<S>,
    with_scale: bool,
) -> Result<Similarity<S>, EvalError> {
    let (mm, md, h, var) = moments(n, model, data);
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(EvalError::Degenerate(
            "SVD of the cross-covariance failed".into(),
        ));
    };
    let d = svd.singular_values;
    // Singular values are sorted descending; rank < 2 leaves the rotation undetermined.
    if !(d[0].finite() && d[1].finite()) || d[1] <= d[0] * rank_tol::<S>() || d[0] <= S::zero() {
        return Err(EvalError::Degenerate(
            "positions are collinear or coincident: Umeyama alignment is not possible".into(),
        ));
    }
    let mut sd = Matrix3::identity();
    if u.determinant() * vt.determinant() < S::zero() {
        sd[(2, 2)] = -S::one();
    }
    let r = u * sd * vt;
    let s = if with_scale {
        if var <= S::zero() || !var.finite() {
            return Err(EvalError::Degenerate(
                "estimate positions coincide: no scale".into(),
            ));
        }
        (d[0] * sd[(0, 0)] + d[1] * sd[(1, 1)] + d[2] * sd[(2, 2)]) / var
    } else {
        S::one()
    };
    let rot = SO3::from_matrix(&r);
    Ok(Similarity {
        r: rot,
        t: mm - rot.act(&md) * s,
        s,
    })
}

/// Best yaw ψ maximizing tr(R_z(ψ)ᵀ C): ψ = atan2(C₁₀ − C₀₁, C₀₀ + C₁₁).
fn best_yaw<S: Scalar>(c: &Matrix3<S>) -> Option<S> {
    let (a, b) = (c[(1, 0)] - c[(0, 1)], c[(0, 0)] + c[(1, 1)]);
    let scale = c.amax();
    (a.abs().max(b.abs()) > scale * rank_tol::<S>() && scale > S::zero()).then(|| a.atan2(b))
}

/// Relative threshold below which a cross-covariance direction counts as absent: 1e-12 in f64,
/// scaled with the precision otherwise (round-off alone puts f32 points on a line ~1e-7 off it).
fn rank_tol<S: Scalar>() -> S {
    S::c(1e-12).max(S::EPSILON * S::c(100.0))
}

fn rot_z<S: Scalar>(yaw: S) -> SO3<S> {
    SO3::exp(&Vector3::new(S::zero(), S::zero(), yaw))
}

/// ov_eval's 4-DoF alignment: yaw about z and translation, least squares on positions
/// (no scale). Needs the positions not to be all on one vertical line.
pub fn align_pos_yaw<S: Scalar>(
    model: &[Vector3<S>],
    data: &[Vector3<S>],
) -> Result<Similarity<S>, EvalError> {
    check_len(model, data, 3)?;
    pos_yaw_by(model.len(), |k| model[k], |k| data[k])
}

/// [`align_pos_yaw`] of the `n` points `model(i)`, `data(i)` (n ≥ 3, checked by the caller).
fn pos_yaw_by<S: Scalar>(
    n: usize,
    model: impl Fn(usize) -> Vector3<S>,
    data: impl Fn(usize) -> Vector3<S>,
) -> Result<Similarity<S>, EvalError> {
    let (mm, md, h, _) = moments(n, model, data);
    let yaw = best_yaw(&h).ok_or_else(|| {
        EvalError::Degenerate("positions have no horizontal extent: yaw is undetermined".into())
    })?;
    let r = rot_z(yaw);
    Ok(Similarity {
        r,
        t: mm - r.act(&md),
        s: S::one(),
    })
}

/// ov_eval's single-pose alignments (`align_first = 1`): SE3 maps the first estimated pose onto
/// the first ground-truth pose; posyaw takes the yaw of `R_gt R_estᵀ` and matches the positions.
pub fn align_single<S: Scalar>(
    mode: AlignMode,
    model: &SE3<S>,
    data: &SE3<S>,
) -> Result<Similarity<S>, EvalError> {
    let r = match mode {
        AlignMode::None => return Ok(Similarity::identity()),
        AlignMode::Se3 => model.r * data.r.inverse(),
        AlignMode::PosYaw => {
            let c = (model.r * data.r.inverse()).matrix();
            rot_z(best_yaw(&c).ok_or_else(|| {
                EvalError::Degenerate(
                    "first pose is rolled/pitched by 90°: yaw undetermined".into(),
                )
            })?)
        }
        AlignMode::Sim3 => {
            return Err(EvalError::TooFewPoses {
                n: 1,
                need: 3,
                what: "sim3 alignment",
            });
        }
    };
    Ok(Similarity {
        r,
        t: model.t - r.act(&data.t),
        s: S::one(),
    })
}

/// Aligns `data` onto `model` with `mode`, using the first `first` pairs only if given
/// (`Some(1)`: ov_eval's single-pose variant).
pub fn align<S: Scalar>(
    mode: AlignMode,
    model: &[SE3<S>],
    data: &[SE3<S>],
    first: Option<usize>,
) -> Result<Similarity<S>, EvalError> {
    assert_eq!(
        model.len(),
        data.len(),
        "alignment inputs of unequal length"
    );
    align_by(mode, model.len(), |k| model[k], |k| data[k], first)
}

/// [`align`] of the `n` pose pairs `model(i)`, `data(i)`, read where they are (nothing is
/// copied: the evaluation of a long run holds only the estimates).
pub fn align_by<S: Scalar>(
    mode: AlignMode,
    n: usize,
    model: impl Fn(usize) -> SE3<S>,
    data: impl Fn(usize) -> SE3<S>,
    first: Option<usize>,
) -> Result<Similarity<S>, EvalError> {
    let n = first.map_or(n, |f| f.min(n));
    if mode == AlignMode::None {
        return Ok(Similarity::identity());
    }
    if n == 0 {
        return Err(EvalError::TooFewPoses {
            n: 0,
            need: 1,
            what: "alignment",
        });
    }
    if first == Some(1) {
        return align_single(mode, &model(0), &data(0));
    }
    if n < 3 {
        return Err(EvalError::TooFewPoses {
            n,
            need: 3,
            what: "alignment",
        });
    }
    let (pm, pd) = (|k| model(k).t, |k| data(k).t);
    match mode {
        AlignMode::Se3 => umeyama_by(n, pm, pd, false),
        AlignMode::Sim3 => umeyama_by(n, pm, pd, true),
        AlignMode::PosYaw => pos_yaw_by(n, pm, pd),
        AlignMode::None => Ok(Similarity::identity()),
    }
}
