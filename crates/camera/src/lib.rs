//! Camera models: pinhole-radtan, Kannala-Brandt KB4, double sphere, EUCM; project/unproject with
//! Jacobians; stereographic bearings.
//!
//! Every model maps a point `p_c` in the camera frame (z forward) to a distorted pixel `uv` and back
//! to a unit bearing. Validity is reported with `Option`: `None` means the point (or pixel) is outside
//! the model's domain (behind the camera, past the injective range of the distortion, non-finite
//! input or output). No function returns NaN.
//!
//! Back ends that want monomorphized code use the per-model trait [`CameraModel`] (`N` intrinsics,
//! fixed-size Jacobians); everything else uses the run-time enum [`Camera`].

// `!(x > 0)` is deliberate throughout: it is true for NaN, which must count as invalid.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod ds;
mod eucm;
mod kb4;
mod radtan;
mod stereographic;
#[cfg(test)]
mod tests;

pub use ds::DoubleSphere;
pub use eucm::Eucm;
pub use kb4::KannalaBrandt4;
pub use radtan::PinholeRadtan;
pub use stereographic::{
    stereographic_project, stereographic_project_with_jacobian, stereographic_unproject,
    stereographic_unproject_with_jacobian,
};

use geometry::Scalar;
use nalgebra::{DMatrix, Matrix2x3, Matrix3x2, RowVector3, SMatrix, SVector, Vector2, Vector3};

/// One camera model with `N` intrinsic parameters (in the order of [`CameraModelKind::param_names`]).
///
/// Implemented by [`PinholeRadtan`] (N = 8), [`KannalaBrandt4`] (8), [`DoubleSphere`] (6) and [`Eucm`] (6).
pub trait CameraModel<S: Scalar, const N: usize>: Clone + std::fmt::Debug + Send + Sync {
    /// Which model this is.
    const KIND: CameraModelKind;
    /// Builds the model from its parameter vector without range checks (see [`CameraModelKind::check_params`]).
    fn from_vector(p: &SVector<S, N>) -> Self;
    /// The intrinsic parameters.
    fn vector(&self) -> SVector<S, N>;
    /// Projects a camera-frame point to a distorted pixel; `None` outside the model's domain.
    fn project(&self, p_c: &Vector3<S>) -> Option<Vector2<S>>;
    /// Projection with `d uv / d p_c` (2×3) and `d uv / d intrinsics` (2×N).
    fn project_with_jacobians(
        &self,
        p_c: &Vector3<S>,
    ) -> Option<(Vector2<S>, Matrix2x3<S>, SMatrix<S, 2, N>)>;
    /// Unprojects a pixel to a unit bearing; `None` outside the model's image domain.
    fn unproject(&self, uv: &Vector2<S>) -> Option<Vector3<S>> {
        self.unproject_with_jacobian(uv).map(|(b, _)| b)
    }
    /// Unprojection with `d bearing / d uv` (3×2).
    fn unproject_with_jacobian(&self, uv: &Vector2<S>) -> Option<(Vector3<S>, Matrix3x2<S>)>;
}

/// The camera model families rootvio implements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum CameraModelKind {
    /// Pinhole with radial-tangential distortion (fx fy cx cy k1 k2 p1 p2), Kalibr "pinhole-radtan".
    PinholeRadtan,
    /// Kannala–Brandt / equidistant (fx fy cx cy k1 k2 k3 k4), Kalibr "pinhole-equi", Basalt "kb4".
    KannalaBrandt4,
    /// Double sphere (fx fy cx cy xi alpha), Basalt "ds".
    DoubleSphere,
    /// Extended unified camera model (fx fy cx cy alpha beta), Basalt "eucm".
    Eucm,
}

impl CameraModelKind {
    /// All kinds.
    pub const ALL: [CameraModelKind; 4] = [
        CameraModelKind::PinholeRadtan,
        CameraModelKind::KannalaBrandt4,
        CameraModelKind::DoubleSphere,
        CameraModelKind::Eucm,
    ];

    /// Short name: "pinhole-radtan", "kb4", "ds", "eucm".
    pub fn name(self) -> &'static str {
        match self {
            CameraModelKind::PinholeRadtan => "pinhole-radtan",
            CameraModelKind::KannalaBrandt4 => "kb4",
            CameraModelKind::DoubleSphere => "ds",
            CameraModelKind::Eucm => "eucm",
        }
    }

    /// Parameter names, in the order of `params()`.
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            CameraModelKind::PinholeRadtan => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
            CameraModelKind::KannalaBrandt4 => &["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"],
            CameraModelKind::DoubleSphere => &["fx", "fy", "cx", "cy", "xi", "alpha"],
            CameraModelKind::Eucm => &["fx", "fy", "cx", "cy", "alpha", "beta"],
        }
    }

    /// Number of intrinsic parameters.
    pub fn n_params(self) -> usize {
        self.param_names().len()
    }

    /// Parses a model name: the short names above plus the Kalibr/Basalt spellings
    /// ("radtan", "pinhole", "equidistant", "equi", "pinhole-equi", "kannala-brandt", "double-sphere").
    pub fn from_name(name: &str) -> Option<CameraModelKind> {
        match name.trim().to_ascii_lowercase().as_str() {
            "pinhole-radtan" | "radtan" | "pinhole_radtan" | "radial-tangential" => {
                Some(CameraModelKind::PinholeRadtan)
            }
            "kb4" | "equidistant" | "equi" | "pinhole-equi" | "pinhole_equi" | "kannala-brandt"
            | "kannala_brandt" | "kannalabrandt4" => Some(CameraModelKind::KannalaBrandt4),
            "ds" | "double-sphere" | "double_sphere" | "doublesphere" => {
                Some(CameraModelKind::DoubleSphere)
            }
            "eucm" | "extended-unified" => Some(CameraModelKind::Eucm),
            _ => None,
        }
    }

    /// Range checks on a parameter vector (length, finiteness, positive focal lengths, model ranges).
    pub fn check_params(self, p: &[f64]) -> Result<(), CameraError> {
        let names = self.param_names();
        if p.len() != names.len() {
            return Err(CameraError::ParamCount {
                model: self.name(),
                expected: names.len(),
                got: p.len(),
            });
        }
        let bad = |i: usize, why: &'static str| CameraError::BadParam {
            model: self.name(),
            name: names[i],
            value: p[i],
            why,
        };
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(bad(i, "not finite"));
        }
        if let Some(i) = (0..2).find(|&i| p[i] <= 0.0) {
            return Err(bad(i, "focal length must be > 0"));
        }
        match self {
            CameraModelKind::PinholeRadtan | CameraModelKind::KannalaBrandt4 => {}
            CameraModelKind::DoubleSphere => {
                if p[4] <= -1.0 || p[4] >= 1.0 {
                    return Err(bad(4, "xi must be in (-1, 1)"));
                }
                if !(0.0..=1.0).contains(&p[5]) {
                    return Err(bad(5, "alpha must be in [0, 1]"));
                }
            }
            CameraModelKind::Eucm => {
                if !(0.0..=1.0).contains(&p[4]) {
                    return Err(bad(4, "alpha must be in [0, 1]"));
                }
                if p[5] <= 0.0 {
                    return Err(bad(5, "beta must be > 0"));
                }
            }
        }
        Ok(())
    }
}

impl std::fmt::Display for CameraModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Invalid camera parameters.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// Wrong number of parameters for the model.
    #[error("camera model {model} takes {expected} parameters, got {got}")]
    ParamCount {
        model: &'static str,
        expected: usize,
        got: usize,
    },
    /// A parameter outside its valid range.
    #[error("camera model {model}: parameter {name} = {value} is invalid ({why})")]
    BadParam {
        model: &'static str,
        name: &'static str,
        value: f64,
        why: &'static str,
    },
}

/// A camera of any of the supported models (run-time dispatch).
#[derive(Clone, Debug, PartialEq)]
pub enum Camera<S: Scalar> {
    PinholeRadtan(PinholeRadtan<S>),
    KannalaBrandt4(KannalaBrandt4<S>),
    DoubleSphere(DoubleSphere<S>),
    Eucm(Eucm<S>),
}

/// Dispatches `$body` with `$m` bound to the inner model.
macro_rules! dispatch {
    ($self:expr, $m:ident => $body:expr) => {
        match $self {
            Camera::PinholeRadtan($m) => $body,
            Camera::KannalaBrandt4($m) => $body,
            Camera::DoubleSphere($m) => $body,
            Camera::Eucm($m) => $body,
        }
    };
}

fn to_dyn<S: Scalar, const N: usize>(j: SMatrix<S, 2, N>) -> DMatrix<S> {
    DMatrix::from_fn(2, N, |r, c| j[(r, c)])
}

impl<S: Scalar> Camera<S> {
    /// Builds a camera from f64 parameters (order of [`CameraModelKind::param_names`]), range-checked.
    pub fn from_params(model: CameraModelKind, p: &[f64]) -> Result<Camera<S>, CameraError> {
        model.check_params(p)?;
        let c = |i: usize| S::c(p[i]);
        Ok(match model {
            CameraModelKind::PinholeRadtan => {
                Camera::PinholeRadtan(PinholeRadtan::from_vector(&SVector::from_fn(|i, _| c(i))))
            }
            CameraModelKind::KannalaBrandt4 => {
                Camera::KannalaBrandt4(KannalaBrandt4::from_vector(&SVector::from_fn(|i, _| c(i))))
            }
            CameraModelKind::DoubleSphere => {
                Camera::DoubleSphere(DoubleSphere::from_vector(&SVector::from_fn(|i, _| c(i))))
            }
            CameraModelKind::Eucm => {
                Camera::Eucm(Eucm::from_vector(&SVector::from_fn(|i, _| c(i))))
            }
        })
    }

    /// The model family.
    pub fn kind(&self) -> CameraModelKind {
        match self {
            Camera::PinholeRadtan(_) => CameraModelKind::PinholeRadtan,
            Camera::KannalaBrandt4(_) => CameraModelKind::KannalaBrandt4,
            Camera::DoubleSphere(_) => CameraModelKind::DoubleSphere,
            Camera::Eucm(_) => CameraModelKind::Eucm,
        }
    }

    /// "pinhole-radtan", "kb4", "ds" or "eucm".
    pub fn model_name(&self) -> &'static str {
        self.kind().name()
    }

    /// Number of intrinsic parameters.
    pub fn n_params(&self) -> usize {
        self.kind().n_params()
    }

    /// Intrinsic parameters in the order of [`CameraModelKind::param_names`].
    pub fn params(&self) -> Vec<S> {
        dispatch!(self, m => m.vector().iter().copied().collect())
    }

    /// [`Camera::params`] without allocating: the first `n_params()` entries, the rest zero.
    pub fn params_array(&self) -> [S; 8] {
        let mut out = [S::zero(); 8];
        dispatch!(self, m => {
            for (o, &v) in out.iter_mut().zip(m.vector().iter()) {
                *o = v;
            }
        });
        out
    }

    /// Replaces the intrinsics (no range check; an optimizer's update).
    ///
    /// Panics if `p.len() != self.n_params()` (a programming error, not user data).
    pub fn set_params(&mut self, p: &[S]) {
        assert_eq!(p.len(), self.n_params(), "Camera::set_params: wrong length");
        match self {
            Camera::PinholeRadtan(m) => {
                *m = PinholeRadtan::from_vector(&SVector::from_column_slice(p))
            }
            Camera::KannalaBrandt4(m) => {
                *m = KannalaBrandt4::from_vector(&SVector::from_column_slice(p))
            }
            Camera::DoubleSphere(m) => {
                *m = DoubleSphere::from_vector(&SVector::from_column_slice(p))
            }
            Camera::Eucm(m) => *m = Eucm::from_vector(&SVector::from_column_slice(p)),
        }
    }

    /// Projects a camera-frame point to a distorted pixel; `None` = invalid (never NaN).
    pub fn project(&self, p_c: &Vector3<S>) -> Option<Vector2<S>> {
        dispatch!(self, m => m.project(p_c))
    }

    /// Projection with `d uv / d p_c` (2×3) and `d uv / d intrinsics` (2×n_params).
    pub fn project_with_jacobians(
        &self,
        p_c: &Vector3<S>,
    ) -> Option<(Vector2<S>, Matrix2x3<S>, DMatrix<S>)> {
        dispatch!(self, m => m.project_with_jacobians(p_c).map(|(uv, jp, ji)| (uv, jp, to_dyn(ji))))
    }

    /// Projection with `d uv / d p_c` (2×3) and `d uv / d intrinsics` padded to a fixed 2×8
    /// (the first `n_params()` columns are valid, the rest zero). Allocation-free, for hot loops
    /// that cannot use the per-model [`CameraModel`] trait directly.
    pub fn project_with_jacobians_fixed(
        &self,
        p_c: &Vector3<S>,
    ) -> Option<(Vector2<S>, Matrix2x3<S>, SMatrix<S, 2, 8>)> {
        dispatch!(self, m => m.project_with_jacobians(p_c).map(|(uv, jp, ji)| (uv, jp, pad8(&ji))))
    }

    /// Unprojects a distorted pixel to a unit bearing; `None` = invalid.
    pub fn unproject(&self, uv: &Vector2<S>) -> Option<Vector3<S>> {
        dispatch!(self, m => m.unproject(uv))
    }

    /// Unprojection with `d bearing / d uv` (3×2).
    pub fn unproject_with_jacobian(&self, uv: &Vector2<S>) -> Option<(Vector3<S>, Matrix3x2<S>)> {
        dispatch!(self, m => m.unproject_with_jacobian(uv))
    }

    /// The same camera in another scalar type.
    pub fn cast<T: Scalar>(&self) -> Camera<T> {
        match self {
            Camera::PinholeRadtan(m) => {
                Camera::PinholeRadtan(PinholeRadtan::from_vector(&cast_vec(&m.vector())))
            }
            Camera::KannalaBrandt4(m) => {
                Camera::KannalaBrandt4(KannalaBrandt4::from_vector(&cast_vec(&m.vector())))
            }
            Camera::DoubleSphere(m) => {
                Camera::DoubleSphere(DoubleSphere::from_vector(&cast_vec(&m.vector())))
            }
            Camera::Eucm(m) => Camera::Eucm(Eucm::from_vector(&cast_vec(&m.vector()))),
        }
    }
}

/// Copies a 2×N intrinsics Jacobian (N ≤ 8) into the left columns of a zeroed 2×8.
#[inline]
fn pad8<S: Scalar, const N: usize>(j: &SMatrix<S, 2, N>) -> SMatrix<S, 2, 8> {
    let mut out = SMatrix::<S, 2, 8>::zeros();
    out.fixed_view_mut::<2, N>(0, 0).copy_from(j);
    out
}

fn cast_vec<S: Scalar, T: Scalar, const N: usize>(v: &SVector<S, N>) -> SVector<T, N> {
    v.map(|x| T::c(x.f64()))
}

/// Whether every component is finite.
#[inline]
pub(crate) fn all_finite<S: Scalar, const R: usize, const C: usize>(m: &SMatrix<S, R, C>) -> bool {
    m.iter().all(|v| v.finite())
}

/// The normalized image point `((u − cx) / fx, (v − cy) / fy)` of pixel `uv` for parameters
/// `p = [fx, fy, cx, cy, ..]`; `None` if `uv` is not finite.
#[inline]
pub(crate) fn pinhole_normalize<S: Scalar, const N: usize>(
    p: &SVector<S, N>,
    uv: &Vector2<S>,
) -> Option<Vector2<S>> {
    all_finite(uv).then(|| Vector2::new((uv.x - p[2]) / p[0], (uv.y - p[3]) / p[1]))
}

/// Jacobians of `uv = (fx x / den + cx, fy y / den + cy)`, the projection shared by the double
/// sphere and EUCM models: `dden` = d den / d p_c, `dden_da`, `dden_db` = d den / d p[4], p[5];
/// `(mx, my) = (x, y) / den`, `idn = 1 / den`. Returns (d uv / d p_c, d uv / d intrinsics).
#[inline]
#[allow(clippy::too_many_arguments)]
pub(crate) fn unified_jacobians<S: Scalar>(
    (fx, fy): (S, S),
    (mx, my): (S, S),
    idn: S,
    dden: RowVector3<S>,
    dden_da: S,
    dden_db: S,
) -> (Matrix2x3<S>, SMatrix<S, 2, 6>) {
    let (one, z) = (S::one(), S::zero());
    let mut jp = Matrix2x3::zeros();
    jp.set_row(0, &((RowVector3::new(one, z, z) - dden * mx) * (fx * idn)));
    jp.set_row(1, &((RowVector3::new(z, one, z) - dden * my) * (fy * idn)));
    #[rustfmt::skip]
    let ji = SMatrix::<S, 2, 6>::from_row_slice(&[
        mx, z, one, z, -fx * mx * idn * dden_da, -fx * mx * idn * dden_db,
        z, my, z, one, -fy * my * idn * dden_da, -fy * my * idn * dden_db,
    ]);
    (jp, ji)
}

/// `Some(x)` if all parts of a projection result are finite.
#[inline]
pub(crate) fn finite_or_none<S: Scalar, const N: usize>(
    uv: Vector2<S>,
    jp: Matrix2x3<S>,
    ji: SMatrix<S, 2, N>,
) -> Option<(Vector2<S>, Matrix2x3<S>, SMatrix<S, 2, N>)> {
    (all_finite(&uv) && all_finite(&jp) && all_finite(&ji)).then_some((uv, jp, ji))
}

/// v / |v| and its Jacobian (I − b bᵀ) / |v|; `None` if |v| is zero or overflows.
#[inline]
pub(crate) fn normalize_jacobian<S: Scalar>(
    v: &Vector3<S>,
) -> Option<(Vector3<S>, nalgebra::Matrix3<S>)> {
    let n = v.norm();
    if !(n > S::zero() && n.finite()) {
        return None;
    }
    let b = v / n;
    Some((b, (nalgebra::Matrix3::identity() - b * b.transpose()) / n))
}
