//! Means and 95 % confidence intervals over episodes, and Welch's test
//! between two samples (Student's t distribution from `statrs`).

use serde::Serialize;

/// The 97.5 % quantile of Student's t with `df` degrees of freedom
/// (`statrs`; infinite for 0).
pub fn t_quantile_975(df: usize) -> f64 {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    match StudentsT::new(0.0, 1.0, df as f64) {
        Ok(t) if df > 0 => t.inverse_cdf(0.975),
        _ => f64::INFINITY,
    }
}

/// A sample mean with the half-width of its 95 % confidence interval
/// (Student's t; 0 for a single sample, where no spread can be estimated).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanCi {
    /// Sample mean.
    pub mean: f64,
    /// Half-width of the 95 % confidence interval of the mean.
    pub ci95: f64,
}

impl MeanCi {
    /// Mean and 95 % CI of `xs` (`NaN` mean for an empty sample).
    pub fn of(xs: &[f64]) -> Self {
        let n = xs.len();
        if n == 0 {
            return MeanCi {
                mean: f64::NAN,
                ci95: f64::NAN,
            };
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return MeanCi { mean, ci95: 0.0 };
        }
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        MeanCi {
            mean,
            ci95: t_quantile_975(n - 1) * (var / n as f64).sqrt(),
        }
    }
}

/// Welch's unequal-variances t-test of two samples: the two-sided p-value
/// of "the means are equal", with the Welch–Satterthwaite degrees of
/// freedom. `NaN` when either sample has fewer than two values or both
/// have zero variance.
pub fn welch_p(a: &[f64], b: &[f64]) -> f64 {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let (na, nb) = (a.len() as f64, b.len() as f64);
    if a.len() < 2 || b.len() < 2 {
        return f64::NAN;
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let var =
        |x: &[f64], m: f64| x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64;
    let (ma, mb) = (mean(a), mean(b));
    let (va, vb) = (var(a, ma) / na, var(b, mb) / nb);
    let se2 = va + vb;
    if se2.is_nan() || se2 <= 0.0 {
        return f64::NAN;
    }
    let t = (ma - mb) / se2.sqrt();
    let df = se2 * se2 / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
    match StudentsT::new(0.0, 1.0, df) {
        Ok(d) => 2.0 * d.cdf(-t.abs()),
        Err(_) => f64::NAN,
    }
}

/// One-sample t-test: the two-sided p-value of "the mean of `xs` is `mu`"
/// (Student's t with n − 1 degrees of freedom). `NaN` for fewer than two
/// values or zero variance.
pub fn one_sample_p(xs: &[f64], mu: f64) -> f64 {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let n = xs.len();
    if n < 2 {
        return f64::NAN;
    }
    let m = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    let se = (var / n as f64).sqrt();
    if se.is_nan() || se <= 0.0 {
        return f64::NAN;
    }
    match StudentsT::new(0.0, 1.0, (n - 1) as f64) {
        Ok(d) => 2.0 * d.cdf(-((m - mu) / se).abs()),
        Err(_) => f64::NAN,
    }
}

/// A p-value as the reports print it: three decimals, "< 0.001" below
/// that, "–" where the test is undefined.
pub fn fmt_p(p: f64) -> String {
    if !p.is_finite() {
        "–".into()
    } else if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("{p:.3}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ci_by_hand() {
        // mean 2.5, s² = 5/3, s/√4 = 0.6455, t(3) = 3.182 → 2.054.
        let m = MeanCi::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        assert!((m.ci95 - 2.0540).abs() < 1e-3, "{}", m.ci95);
        assert_eq!(MeanCi::of(&[7.0]).ci95, 0.0);
        // Printed tables: t(1) = 12.706, t(4) = 2.776, t(7) = 2.365,
        // t(31) = 2.040, t(1000) = 1.962.
        for (df, t) in [
            (1, 12.706),
            (4, 2.776),
            (7, 2.365),
            (31, 2.0395),
            (1000, 1.9623),
        ] {
            assert!((t_quantile_975(df) - t).abs() < 1e-3, "t({df})");
        }
        assert_eq!(t_quantile_975(0), f64::INFINITY);
    }

    #[test]
    fn welch_matches_a_worked_example() {
        // By hand: t = −3.7945, Welch–Satterthwaite df = 4.6127, and the
        // two-sided tail of Student's t there (Simpson's rule on the
        // density) is p = 0.01476.
        let a = [19.8, 20.4, 19.6, 17.8, 18.5, 18.9];
        let b = [28.2, 26.6, 20.1, 23.3, 25.2];
        let p = welch_p(&a, &b);
        assert!((p - 0.01476).abs() < 1e-4, "{p}");
        assert!(welch_p(&a, &a) > 0.99);
        assert!(welch_p(&a[..1], &b).is_nan());
        assert!(welch_p(&[1.0, 1.0], &[1.0, 1.0]).is_nan());
    }

    #[test]
    fn one_sample_matches_a_worked_example() {
        // By hand: mean 5.0, s = 1.5811, se = 0.7071, t = (5 − 3)/0.7071
        // = 2.8284 with 4 df; the two-sided tail of t(4) there is 0.04742.
        let p = one_sample_p(&[3.0, 4.0, 5.0, 6.0, 7.0], 3.0);
        assert!((p - 0.04742).abs() < 1e-4, "{p}");
        assert!(one_sample_p(&[3.0, 4.0, 5.0, 6.0, 7.0], 5.0) > 0.999);
        assert!(one_sample_p(&[1.0], 0.0).is_nan());
        assert!(one_sample_p(&[2.0, 2.0], 0.0).is_nan());
        assert_eq!(fmt_p(0.0004), "< 0.001");
        assert_eq!(fmt_p(0.0456), "0.046");
        assert_eq!(fmt_p(f64::NAN), "–");
    }
}
