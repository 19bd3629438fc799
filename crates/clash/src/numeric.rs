//! Value parsers for numeric flags: each flag is checked when the command line is parsed, so a
//! bad value (`nan`, `inf`, a negative time, a rate outside its range) stops the command with a
//! message naming the range before anything runs, instead of panicking later (`inf` seconds
//! as a `Duration`) or being clamped silently (`0` seconds becoming 1 ms).

/// Longest timeout accepted: one day. Longer waits are a mistake, and `Duration` cannot hold
/// `inf` or 1e20 s.
pub const MAX_TIMEOUT_S: f64 = 86_400.0;

fn number(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if !v.is_finite() {
        return Err(format!("`{s}` is not a finite number"));
    }
    Ok(v)
}

/// A timeout in seconds: finite, > 0 and at most a day.
pub fn seconds(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if !(v > 0.0 && v <= MAX_TIMEOUT_S) {
        return Err(format!(
            "{v} s is not a timeout: give seconds in (0, {MAX_TIMEOUT_S}]"
        ));
    }
    Ok(v)
}

/// A distance in metres (or any positive finite quantity): finite and > 0.
pub fn positive(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v <= 0.0 {
        return Err(format!("{v} must be greater than 0"));
    }
    Ok(v)
}

/// Finite and ≥ 0 (a sampling temperature, a weight).
pub fn non_negative(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v < 0.0 {
        return Err(format!("{v} must be 0 or more"));
    }
    Ok(v)
}

/// A probability, a threshold on one, or a confidence: in [0, 1].
pub fn unit(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if !(0.0..=1.0).contains(&v) {
        return Err(format!("{v} must lie in [0, 1]"));
    }
    Ok(v)
}

/// A miscoverage rate ε: in (0, 1).
pub fn open_unit(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if !(v > 0.0 && v < 1.0) {
        return Err(format!("{v} must lie in (0, 1)"));
    }
    Ok(v)
}

/// A share of a set: in (0, 1].
pub fn share(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if !(v > 0.0 && v <= 1.0) {
        return Err(format!("{v} must lie in (0, 1]"));
    }
    Ok(v)
}

/// A count that must be at least 1 (samples, steps, threads, tokens, a batch).
pub fn at_least_one(s: &str) -> Result<usize, String> {
    let v: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a whole number"))?;
    if v == 0 {
        return Err("must be at least 1".into());
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeouts_refuse_what_a_duration_cannot_hold_or_would_clamp() {
        for bad in ["inf", "1e20", "nan", "0", "-5", "abc", "86400.5"] {
            assert!(seconds(bad).is_err(), "{bad} accepted");
        }
        assert_eq!(seconds("0.5"), Ok(0.5));
        assert_eq!(seconds("86400"), Ok(86_400.0));
    }

    #[test]
    fn ranges_are_checked_at_their_edges() {
        assert!(unit("1").is_ok() && unit("0").is_ok() && unit("1.01").is_err());
        assert!(open_unit("0").is_err() && open_unit("1").is_err() && open_unit("0.1").is_ok());
        assert!(share("2").is_err() && share("1").is_ok() && share("0").is_err());
        assert!(positive("nan").is_err() && positive("0").is_err() && positive("3").is_ok());
        assert!(non_negative("-0.1").is_err() && non_negative("0").is_ok());
        assert!(at_least_one("0").is_err() && at_least_one("-1").is_err());
        assert_eq!(at_least_one("8"), Ok(8));
    }
}
