//! The value checks every file's `validate` is made of: each returns the dotted key and what
//! is wrong with the value.

use crate::BadKey;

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

#[cfg(test)]
mod tests {
    use super::*;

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
