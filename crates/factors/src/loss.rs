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
            Loss::Cauchy(c) => 0.5 * c * c * ((n * n) / (c * c)).ln_1p(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOSSES: [Loss; 5] = [
        Loss::Trivial,
        Loss::Huber(1.0),
        Loss::Huber(2.5),
        Loss::Cauchy(1.0),
        Loss::Cauchy(3.0),
    ];

    /// IRLS consistency: the weight is the cost's derivative over the norm, dρ/dn = w(n)·n,
    /// on both sides of the Huber threshold and across the Cauchy scale.
    #[test]
    fn weight_is_cost_derivative_over_norm() {
        let h = 1e-6;
        for loss in LOSSES {
            for n in [0.01, 0.3, 0.9, 1.2, 2.0, 3.7, 10.0, 100.0] {
                let num = (loss.cost(n + h) - loss.cost(n - h)) / (2.0 * h);
                let ana = loss.weight(n) * n;
                assert!(
                    (num - ana).abs() < 1e-7 * (1.0 + ana.abs()),
                    "{loss:?} n = {n}: dρ/dn = {num}, w·n = {ana}"
                );
            }
        }
    }

    /// Small residuals: every loss is least squares, ρ ≈ ½n², w → 1.
    #[test]
    fn small_residual_limit() {
        for loss in LOSSES {
            for n in [1e-8, 1e-4, 1e-3] {
                let rel = (loss.cost(n) - 0.5 * n * n).abs() / (0.5 * n * n);
                assert!(rel < 1e-5, "{loss:?} n = {n}: ρ = {}", loss.cost(n));
                assert!((loss.weight(n) - 1.0).abs() < 1e-5, "{loss:?} n = {n}");
            }
            assert_eq!(loss.weight(0.0), 1.0);
            assert_eq!(loss.cost(0.0), 0.0);
        }
    }

    /// Large residuals: Huber grows linearly (w = k/n), Cauchy logarithmically; both are
    /// continuous at their scale and below least squares beyond it.
    #[test]
    fn robust_tails() {
        let k = 1.5;
        let hub = Loss::Huber(k);
        assert!((hub.weight(30.0) - k / 30.0).abs() < 1e-15);
        assert!((hub.cost(k + 1e-12) - hub.cost(k - 1e-12)).abs() < 1e-9);
        let cau = Loss::Cauchy(1.0);
        assert!((cau.weight(3.0) - 0.1).abs() < 1e-15);
        for loss in [hub, cau] {
            for n in [2.0, 5.0, 50.0] {
                assert!(loss.cost(n) < 0.5 * n * n, "{loss:?} n = {n}");
                assert!(loss.weight(n) < 1.0 && loss.weight(n) > 0.0);
            }
        }
        assert_eq!(Loss::Trivial.weight(1e6), 1.0);
    }
}
