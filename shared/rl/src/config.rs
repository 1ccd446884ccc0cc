//! Configuration errors shared by every environment and algorithm `Config`.

/// A configuration value that is out of range or contradicts another one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {reason}")]
pub struct ConfigError {
    /// The key as the user writes it, e.g. `algorithm.learning_rate`.
    pub key: String,
    pub reason: String,
}

impl ConfigError {
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            reason: reason.into(),
        }
    }
}

/// Check that `value` lies in `[low, high]`; `key` names it in the error.
pub fn check_range(key: &str, value: f64, low: f64, high: f64) -> Result<(), ConfigError> {
    if value.is_finite() && (low..=high).contains(&value) {
        Ok(())
    } else {
        let (value, low, high) = (short(value), short(low), short(high));
        Err(ConfigError::new(
            key,
            format!("{value} is outside [{low}, {high}]"),
        ))
    }
}

/// Check that `low < value ≤ high` (a discount in (0, 1], say).
pub fn check_above_up_to(key: &str, value: f64, low: f64, high: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > low && value <= high {
        Ok(())
    } else {
        let (value, low, high) = (short(value), short(low), short(high));
        Err(ConfigError::new(
            key,
            format!("{value} is outside ({low}, {high}]"),
        ))
    }
}

/// A number as a person reads it in an error: exponent form when very small or large.
fn short(value: f64) -> String {
    let magnitude = value.abs();
    if value != 0.0 && value.is_finite() && !(1e-4..1e9).contains(&magnitude) {
        format!("{value:e}")
    } else {
        format!("{value}")
    }
}

/// Check that `value` is finite and strictly positive.
pub fn check_positive(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("{value} must be a positive number"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_errors_name_the_key_and_read_well() {
        let err =
            check_range("algorithm.rate", -1.0, f64::MIN_POSITIVE, 1.0).expect_err("out of range");
        assert_eq!(
            err.to_string(),
            "algorithm.rate: -1 is outside [2.2250738585072014e-308, 1]"
        );
        assert!(check_above_up_to("algorithm.discount", 0.0, 0.0, 1.0).is_err());
        assert!(check_above_up_to("algorithm.discount", 1.0, 0.0, 1.0).is_ok());
        assert!(check_positive("env.mass", f64::NAN).is_err());
        assert!(check_range("x", f64::INFINITY, 0.0, f64::INFINITY).is_err());
    }
}
