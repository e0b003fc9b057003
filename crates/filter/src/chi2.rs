//! 95 % quantiles of the χ² distribution: a table for 1–30 degrees of freedom, the
//! Wilson–Hilferty approximation above (relative error < 0.1 % there).

const Q95: [f64; 30] = [
    3.841, 5.991, 7.815, 9.488, 11.070, 12.592, 14.067, 15.507, 16.919, 18.307, 19.675, 21.026,
    22.362, 23.685, 24.996, 26.296, 27.587, 28.869, 30.144, 31.410, 32.671, 33.924, 35.172, 36.415,
    37.652, 38.885, 40.113, 41.337, 42.557, 43.773,
];

/// The 95 % quantile of χ²(dof) (`dof ≥ 1`; 0 gives 0).
pub fn chi2_95(dof: usize) -> f64 {
    match dof {
        0 => 0.0,
        d if d <= Q95.len() => Q95[d - 1],
        d => {
            let k = d as f64;
            let z = 1.644_853_626_951_472_2;
            let a = 2.0 / (9.0 * k);
            k * (1.0 - a + z * a.sqrt()).powi(3)
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn table_and_approximation_meet() {
        // Wilson–Hilferty at 30 dof vs the table
        let k = 30.0f64;
        let a = 2.0 / (9.0 * k);
        let wh = k * (1.0 - a + 1.644_853_626_951_472_2 * a.sqrt()).powi(3);
        assert!((wh - super::chi2_95(30)).abs() / super::chi2_95(30) < 1e-3);
        // 100 dof: 124.342
        assert!((super::chi2_95(100) - 124.342).abs() < 0.05);
        assert!(super::chi2_95(31) > super::chi2_95(30));
    }
}
