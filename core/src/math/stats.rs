//! Statistics: log-gamma, the regularised incomplete gamma function and the chi-square
//! quantile (for confidence regions of Gaussians); the Wilson interval of a success rate; the
//! mean and spread over seeds and the median over repeats.

/// The 95% Wilson score interval of `k` successes in `n` trials.
pub fn wilson_interval(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (n, p, z) = (n as f64, k as f64 / n as f64, 1.959_963_984_540_054);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // At no successes (all successes) the bound is 0 (1) exactly; the subtraction leaves
    // rounding above it (5.6e-17 at 0 of 10), which put a whisker's end above its bar.
    let low = if k == 0 { 0.0 } else { (centre - half).max(0.0) };
    let high = if k as f64 == n { 1.0 } else { (centre + half).min(1.0) };
    [low, high]
}

/// The mean and the population standard deviation of `v` ((0, 0) when empty).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// The median of `v` (NaN when empty).
pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// ln Gamma(x) for x > 0 (Lanczos, about 15 significant digits).
pub(crate) fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// P(a, x), the regularised lower incomplete gamma function.
pub(crate) fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x < a + 1.0 {
        // Series.
        let mut sum = 1.0 / a;
        let mut term = sum;
        let mut n = a;
        for _ in 0..1000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() - x + a * x.ln() - ln_gamma(a)).exp()
    } else {
        // Continued fraction for Q (Lentz).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (-x + a * x.ln() - ln_gamma(a)).exp() * h
    }
}

/// The `p` quantile of the chi-square distribution with `dof` degrees of freedom: the squared
/// Mahalanobis radius holding probability `p` of a `dof`-dimensional Gaussian.
pub(crate) fn chi2_quantile(dof: usize, p: f64) -> f64 {
    let a = dof as f64 / 2.0;
    let (mut lo, mut hi) = (0.0, 1.0);
    while gamma_p(a, hi / 2.0) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if gamma_p(a, mid / 2.0) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi_square_quantiles_match_tables() {
        // scipy.stats.chi2.ppf values.
        assert!((chi2_quantile(1, 0.95) - 3.841_458_820_694_124).abs() < 1e-9);
        assert!((chi2_quantile(2, 0.5) - 1.386_294_361_119_890_6).abs() < 1e-9);
        assert!((chi2_quantile(3, 0.7) - 3.664_870_783_170_316).abs() < 1e-9);
        assert!((chi2_quantile(6, 0.99) - 16.811_893_829_770_93).abs() < 1e-8);
    }

    #[test]
    fn wilson_interval_matches_reference_values() {
        // 37 of 50: the Wilson interval is (0.6045, 0.8413).
        let [lo, hi] = wilson_interval(37, 50);
        assert!((lo - 0.6045).abs() < 1e-3 && (hi - 0.8413).abs() < 1e-3, "{lo} {hi}");
        assert_eq!(wilson_interval(0, 0), [0.0, 1.0]);
        let [lo, hi] = wilson_interval(10, 10);
        assert!(hi == 1.0 && (lo - 0.7225).abs() < 1e-3, "{lo}");
    }

    /// Regression: 0 of 10 gave a lower bound of 5.6e-17, above the 0% it bounds.
    #[test]
    fn wilson_interval_at_no_successes_starts_at_exactly_zero() {
        for n in [1, 3, 10, 30, 100] {
            let [lo, hi] = wilson_interval(0, n);
            assert_eq!(lo, 0.0, "0 of {n}");
            assert!(hi > 0.0 && hi < 1.0);
            assert_eq!(wilson_interval(n, n)[1], 1.0, "{n} of {n}");
        }
    }

    #[test]
    fn mean_std_and_median_summarise_seeds_and_repeats() {
        assert_eq!(mean_std(&[]), (0.0, 0.0));
        let (m, s) = mean_std(&[0.9, 0.95, 1.0]);
        assert!((m - 0.95).abs() < 1e-12 && (s - 0.040_824_829).abs() < 1e-8, "{m} {s}");
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(Vec::new()).is_nan());
    }

    #[test]
    fn ln_gamma_known_values() {
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-12);
    }
}
