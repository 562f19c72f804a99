//! The value checks every file's `validate` is made of: each returns the dotted key and what
//! is wrong with the value.

use crate::BadKey;
use std::fmt::Debug;
use std::ops::RangeInclusive;

/// `Ok` when `ok`, else `key` with the `message`.
///
/// ```
/// assert!(scarad_config::check(true, "cycle.rate_hz", || "never shown".into()).is_ok());
/// let (key, message) = scarad_config::check(false, "cycle.rate_hz", || "must be positive".into()).unwrap_err();
/// assert_eq!((key, message.as_str()), ("cycle.rate_hz", "must be positive"));
/// ```
pub fn check(ok: bool, key: &'static str, message: impl FnOnce() -> String) -> Result<(), BadKey> {
    if ok {
        Ok(())
    } else {
        Err((key, message()))
    }
}

/// Every one of `values` is finite and above zero.
pub fn positive(key: &'static str, values: &[f64]) -> Result<(), BadKey> {
    check(values.iter().all(|v| v.is_finite() && *v > 0.0), key, || {
        format!("must be positive and finite, got {values:?}")
    })
}

/// `v` is finite and at least zero.
pub fn non_negative(key: &'static str, v: f64) -> Result<(), BadKey> {
    check(v.is_finite() && v >= 0.0, key, || format!("must be zero or positive, got {v}"))
}

/// Every one of `values` is in `range` (so finite, where the range is), in `unit`. The
/// refusal names the first value outside, by its index when there are several.
///
/// ```
/// let (key, message) = scarad_config::in_range("cycle.missing_tpdo_fault_cycles", &[4_000_000_000u32], 1..=100, "cycles").unwrap_err();
/// assert_eq!((key, message.as_str()), ("cycle.missing_tpdo_fault_cycles", "= 4000000000 cycles, outside the allowed [1, 100] cycles"));
/// ```
pub fn in_range<T: PartialOrd + Debug>(
    key: &'static str,
    values: &[T],
    range: RangeInclusive<T>,
    unit: &str,
) -> Result<(), BadKey> {
    let allowed = || format!("[{:?}, {:?}] {unit}", range.start(), range.end());
    refuse_first(key, values, |v| range.contains(v), unit, allowed)
}

/// Every one of `values` is above zero and at most `max` (so finite), in `unit`.
pub fn positive_at_most(key: &'static str, values: &[f64], max: f64, unit: &str) -> Result<(), BadKey> {
    refuse_first(key, values, |v| *v > 0.0 && *v <= max, unit, || format!("(0, {max:?}] {unit}"))
}

/// The refusal of the first of `values` that is not `ok`: `= v unit` (`[i] = v unit` in an
/// array), and the `allowed` range.
fn refuse_first<T: Debug>(
    key: &'static str,
    values: &[T],
    ok: impl Fn(&T) -> bool,
    unit: &str,
    allowed: impl FnOnce() -> String,
) -> Result<(), BadKey> {
    match values.iter().position(|v| !ok(v)) {
        None => Ok(()),
        Some(i) => {
            let index = if values.len() > 1 { format!("[{i}] ") } else { String::new() };
            Err((key, format!("{index}= {:?} {unit}, outside the allowed {}", values[i], allowed())))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_out_of_range_is_named_by_its_index_with_the_range() {
        assert!(in_range("l.q", &[-360.0, 360.0], -360.0..=360.0, "°").is_ok());
        let (key, message) = in_range("l.q", &[0.0, f64::NEG_INFINITY], -360.0..=360.0, "°").unwrap_err();
        assert_eq!((key, message.as_str()), ("l.q", "[1] = -inf °, outside the allowed [-360.0, 360.0] °"));
        assert_eq!(
            in_range("l.q", &[f64::NAN], -1.0..=1.0, "rad").unwrap_err().1,
            "= NaN rad, outside the allowed [-1.0, 1.0] rad"
        );
        assert!(positive_at_most("l.e", &[1e-9, 1.5], 1.5, "rad").is_ok());
        for bad in [0.0, -1.0, 1.6, 1e9, f64::INFINITY, f64::NAN] {
            let (key, message) = positive_at_most("l.e", &[bad], 1.5, "rad").unwrap_err();
            assert_eq!((key, message), ("l.e", format!("= {bad:?} rad, outside the allowed (0, 1.5] rad")));
        }
    }

    #[test]
    fn positive_refuses_zero_negative_infinite_and_nan_and_names_the_key() {
        assert!(positive("a.b", &[1.0, 1e-300]).is_ok());
        for bad in [0.0, -1.0, f64::INFINITY, f64::NAN] {
            let (key, message) = positive("a.b", &[1.0, bad]).unwrap_err();
            assert_eq!(key, "a.b");
            assert!(message.starts_with("must be positive"), "{message}");
        }
    }

    #[test]
    fn non_negative_takes_zero_and_refuses_negative_and_infinite() {
        assert!(non_negative("k", 0.0).is_ok());
        for bad in [-1e-12, f64::INFINITY, f64::NAN] {
            assert_eq!(non_negative("k", bad).unwrap_err().0, "k");
        }
    }
}
