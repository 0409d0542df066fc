//! Angles: the one wrap convention, (−π, π], used by every estimator, the camera and the tools.

use std::f64::consts::{PI, TAU};

/// Wraps an angle to (−π, π]. Non-finite angles pass through unchanged, so a bad reading stays
/// visibly bad instead of becoming a plausible heading.
pub fn wrap(a_rad: f64) -> f64 {
    if a_rad.is_finite() && (a_rad <= -PI || a_rad > PI) {
        let r = (a_rad + PI).rem_euclid(TAU) - PI;
        if r <= -PI { r + TAU } else { r }
    } else {
        a_rad
    }
}

/// The signed angle from `from_rad` to `to_rad`, wrapped to (−π, π].
pub fn diff(to_rad: f64, from_rad: f64) -> f64 {
    wrap(to_rad - from_rad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_is_half_open() {
        assert!((wrap(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap(-PI) - PI).abs() < 1e-12);
        assert_eq!(wrap(PI), PI);
        assert_eq!(wrap(0.5), 0.5);
        for a in [-10.0, -3.2, 0.0, 3.2, 7.0, 1e6] {
            let w = wrap(a);
            assert!(w > -PI && w <= PI, "{a} → {w}");
            let turns = (a - w) / TAU;
            assert!((turns - turns.round()).abs() < 1e-9, "{a} → {w}");
        }
    }

    #[test]
    fn non_finite_passes_through() {
        assert!(wrap(f64::NAN).is_nan());
        assert_eq!(wrap(f64::INFINITY), f64::INFINITY);
    }

    #[test]
    fn diff_takes_the_short_way() {
        assert!((diff(-3.1, 3.1) - (TAU - 6.2)).abs() < 1e-12);
    }
}
