//! The statistics of a comparison of runs, with episodes as the unit: a 95 % interval on a
//! success rate, and the exact McNemar test between two runs on the same episodes.

/// Wilson's score interval at 95 % (z = 1.96) for `successes` of `n` (Wilson 1927; better
/// behaved than the normal interval near 0 and 1). `(0, 1)` for `n = 0`.
pub fn wilson95(successes: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n = n as f64;
    let p = successes as f64 / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The exact (binomial) McNemar test: `only_a` episodes succeed only in run A, `only_b` only
/// in run B; the two-sided p-value of `min(only_a, only_b)` or fewer under Binomial(b + c,
/// ½), doubled and capped at 1. 1 when no episode differs.
pub fn mcnemar_exact(only_a: usize, only_b: usize) -> f64 {
    let n = only_a + only_b;
    if n == 0 {
        return 1.0;
    }
    let k = only_a.min(only_b);
    // Σ_{i ≤ k} C(n, i) / 2^n in log space (n can be hundreds).
    let ln_half_n = -(n as f64) * std::f64::consts::LN_2;
    let mut ln_c = 0.0f64; // ln C(n, 0)
    let mut total = 0.0f64;
    for i in 0..=k {
        if i > 0 {
            ln_c += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        total += (ln_c + ln_half_n).exp();
    }
    (2.0 * total).min(1.0)
}

/// Paired counts of two runs' successes over the episodes both hold: (only in `a`, only in
/// `b`, in both).
pub fn paired_counts(
    a: &std::collections::BTreeMap<u64, bool>,
    b: &std::collections::BTreeMap<u64, bool>,
) -> (usize, usize, usize) {
    let (mut only_a, mut only_b, mut both) = (0, 0, 0);
    for (id, &sa) in a {
        if let Some(&sb) = b.get(id) {
            match (sa, sb) {
                (true, false) => only_a += 1,
                (false, true) => only_b += 1,
                (true, true) => both += 1,
                _ => {}
            }
        }
    }
    (only_a, only_b, both)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_the_closed_form_on_textbook_cases() {
        // 50 of 100: 0.4038–0.5962; 0 of 10: 0–0.2775 (standard tables).
        let (lo, hi) = wilson95(50, 100);
        assert!(
            (lo - 0.4038).abs() < 1e-4 && (hi - 0.5962).abs() < 1e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson95(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-4, "{hi}");
    }

    #[test]
    fn mcnemar_exact_matches_the_binomial_test() {
        // 135 vs 82 discordant episodes (docs/rsmp.md): 2 · Σ_{i ≤ 82} C(217, i) / 2^217
        // = 0.000391339 (Python's exact integers).
        let p = mcnemar_exact(135, 82);
        assert!((p - 0.000_391_339).abs() < 1e-8, "{p}");
        // 1 vs 5: 2 · (1 + 6) / 64 = 0.21875.
        assert!((mcnemar_exact(1, 5) - 0.21875).abs() < 1e-12);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert_eq!(mcnemar_exact(4, 4), 1.0);
    }
}
