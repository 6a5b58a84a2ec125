//! Numbers as text for people: tables, progress lines and reports share one notion of significant digits.

/// `v` to `digits` significant digits: fixed notation for magnitudes from 1e-4 up to 10^digits, scientific beyond.
pub fn significant(v: f64, digits: u8) -> String {
    let digits = i32::from(digits.max(1));
    if v == 0.0 || !v.is_finite() {
        return shortest(v);
    }
    let exponent = v.abs().log10().floor() as i32;
    if (-4..digits).contains(&exponent) {
        format!("{v:.*}", (digits - 1 - exponent).max(0) as usize)
    } else {
        format!("{v:.*e}", (digits - 1) as usize)
    }
}

/// The shortest round-trip text of `v`, without a long run of zeros for very small or large magnitudes.
pub fn shortest(v: f64) -> String {
    let magnitude = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-5..1e16).contains(&magnitude) {
        v.to_string()
    } else {
        format!("{v:e}")
    }
}

/// A byte count in decimal units to three significant digits: `12.0 TB`, `631 MB`.
pub fn bytes(n: f64) -> String {
    const UNITS: [&str; 6] = ["B", "kB", "MB", "GB", "TB", "PB"];
    let mut v = n.max(0.0);
    let mut unit = 0;
    while v >= 1000.0 && unit + 1 < UNITS.len() {
        v /= 1000.0;
        unit += 1;
    }
    format!("{} {}", significant(v, 3), UNITS[unit])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_losses_keep_their_significant_digits() {
        assert_eq!(significant(1.2346e-5, 4), "1.235e-5");
        assert_eq!(significant(0.012346, 4), "0.01235");
        assert_eq!(significant(123.456, 4), "123.5");
        assert_eq!(significant(-2.5e7, 3), "-2.50e7");
        assert_eq!(significant(0.0, 4), "0");
        assert_eq!(shortest(f64::INFINITY), "inf");
        assert_eq!(bytes(1.2e13), "12.0 TB");
        assert_eq!(bytes(631e6), "631 MB");
        assert_eq!(bytes(12.0), "12.0 B");
    }
}
