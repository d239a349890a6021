//! The validation vocabulary every section uses: one [`Invalid`] value, and the [`Checker`]
//! that collects them all rather than stopping at the first.

/// One invalid configuration value: the key, what it was, what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`{}` = {} is not allowed: expected {}",
            self.key, self.value, self.allowed
        )
    }
}

/// Collects [`Invalid`] values under a section prefix.
#[derive(Debug, Default)]
pub struct Checker {
    issues: Vec<Invalid>,
}

impl Checker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a problem unconditionally.
    pub fn invalid(
        &mut self,
        key: impl Into<String>,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) {
        self.issues.push(Invalid {
            key: key.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        });
    }

    /// Requires `lo <= value <= hi` (and finite).
    pub fn within(&mut self, key: &str, value: f64, lo: f64, hi: f64, unit: &str) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.invalid(key, value, format!("a number from {lo} to {hi} {unit}"));
        }
    }

    /// Requires `value > 0` (and finite).
    pub fn positive(&mut self, key: &str, value: f64, unit: &str) {
        if !(value.is_finite() && value > 0.0) {
            self.invalid(key, value, format!("a positive number of {unit}"));
        }
    }

    /// Requires `value >= 0` (and finite).
    pub fn non_negative(&mut self, key: &str, value: f64, unit: &str) {
        if !(value.is_finite() && value >= 0.0) {
            self.invalid(key, value, format!("zero or a positive number of {unit}"));
        }
    }

    pub fn into_result(self) -> Result<(), Vec<Invalid>> {
        if self.issues.is_empty() {
            Ok(())
        } else {
            Err(self.issues)
        }
    }

    pub fn issues(&self) -> &[Invalid] {
        &self.issues
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_range_checks_refuse_out_of_range_and_non_finite_values() {
        let mut c = Checker::new();
        c.within("a", 0.0, 0.0, 1.0, "units");
        c.within("b", 1.0, 0.0, 1.0, "units");
        c.within("c", 1.5, 0.0, 1.0, "units");
        c.within("d", f64::NAN, 0.0, 1.0, "units");
        c.positive("e", 0.0, "units");
        c.positive("f", f64::INFINITY, "units");
        c.non_negative("g", 0.0, "units");
        c.non_negative("h", -0.1, "units");
        let keys: Vec<_> = c.issues().iter().map(|i| i.key.as_str()).collect();
        assert_eq!(keys, ["c", "d", "e", "f", "h"]);
    }

    #[test]
    fn every_issue_is_kept_and_reads_as_key_value_and_what_is_allowed() {
        let mut c = Checker::new();
        assert_eq!(Checker::new().into_result(), Ok(()));
        c.positive("room.width_mm", -1.0, "millimetres");
        c.invalid("places.home", "(missing)", "a `home` place");
        let issues = c.into_result().unwrap_err();
        assert_eq!(issues.len(), 2);
        assert_eq!(
            issues[0].to_string(),
            "`room.width_mm` = -1 is not allowed: expected a positive number of millimetres"
        );
    }
}
