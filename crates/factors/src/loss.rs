//! Robust losses as iteratively reweighted least squares: a weight `w(‖r‖)` on the squared
//! residual and the robust cost `ρ(‖r‖²)`.

/// A robust loss on the norm of a (whitened) residual.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    /// Plain least squares.
    Trivial,
    /// Huber with threshold `k` (same units as the residual norm): quadratic below `k`,
    /// linear above.
    Huber(f64),
    /// Cauchy with scale `c`: `ρ = c²/2 · ln(1 + s/c²)`.
    Cauchy(f64),
}

impl Loss {
    /// IRLS weight for residual norm `n` (Basalt: Huber `w = min(1, k/n)`).
    pub fn weight(&self, n: f64) -> f64 {
        match *self {
            Loss::Trivial => 1.0,
            Loss::Huber(k) => {
                if n <= k {
                    1.0
                } else {
                    k / n
                }
            }
            Loss::Cauchy(c) => 1.0 / (1.0 + (n * n) / (c * c)),
        }
    }

    /// Robust cost `ρ` of residual norm `n`, scaled so that `ρ ≈ ½n²` for small `n`.
    pub fn cost(&self, n: f64) -> f64 {
        match *self {
            Loss::Trivial => 0.5 * n * n,
            Loss::Huber(k) => {
                if n <= k {
                    0.5 * n * n
                } else {
                    k * (n - 0.5 * k)
                }
            }
            Loss::Cauchy(c) => 0.5 * c * c * (1.0 + (n * n) / (c * c)).ln(),
        }
    }
}
