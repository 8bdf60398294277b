//! The range checks of every crate's settings, in one place. Each names the key (its dotted
//! path, e.g. `silo.orifice_diameter`), the value and the rule it breaks; the crates' error
//! enums take an [`Invalid`] as their own "invalid value" case.
//!
//! ```
//! use silo_model::validate::{Invalid, positive};
//!
//! assert!(positive("silo.radius", 0.015).is_ok());
//! let e: Invalid = positive("silo.radius", f64::NAN).unwrap_err();
//! assert_eq!(e.to_string(), "invalid `silo.radius` = NaN: must be a finite number > 0");
//! ```

use thiserror::Error;

/// A value out of its range.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("invalid `{field}` = {value}: {reason}")]
pub struct Invalid {
    /// dotted path of the key, e.g. `silo.orifice_diameter`
    pub field: String,
    /// the offending value
    pub value: f64,
    /// what the value must satisfy
    pub reason: String,
}

impl Invalid {
    /// `field` = `value` breaks `reason`.
    pub fn new(field: &str, value: f64, reason: impl Into<String>) -> Self {
        Self {
            field: field.to_string(),
            value,
            reason: reason.into(),
        }
    }
}

/// Requires `value` to be finite and strictly positive.
pub fn positive(field: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(field, value, "must be a finite number > 0"))
    }
}

/// Requires `value` to be finite and non-negative.
pub fn non_negative(field: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(field, value, "must be a finite number >= 0"))
    }
}

/// Requires `value` to be finite.
pub fn finite(field: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(field, value, "must be a finite number"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_check_refuses_what_its_rule_excludes_and_names_the_key() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(positive("a.b", bad).unwrap_err().field, "a.b");
        }
        assert!(positive("a", f64::MIN_POSITIVE).is_ok());
        assert!(non_negative("a", 0.0).is_ok());
        for bad in [-1e-300, f64::NAN, f64::NEG_INFINITY] {
            assert!(non_negative("a", bad).is_err());
        }
        assert!(finite("a", -1e300).is_ok());
        assert!(finite("a", f64::INFINITY).is_err());
        assert_eq!(
            non_negative("x", -2.0).unwrap_err().to_string(),
            "invalid `x` = -2: must be a finite number >= 0"
        );
    }
}
