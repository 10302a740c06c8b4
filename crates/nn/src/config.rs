//! The one validation convention of posekit's configs.
//!
//! Every config has `validate(&self) -> Result<(), ConfigError>`, which
//! names the field at fault and says what is wrong with it; a caller that
//! takes a config from a file (a run's `config.json`, a user's TOML) calls
//! it and reports the error. `init` calls it too and panics with the
//! module's name and the reason (burn's pattern: a config built in code
//! with an impossible value is a programming error).

/// A config value out of range, named by its field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("config {field}: {reason}")]
pub struct ConfigError {
    /// The field at fault (`input`, `model.num_classes`, ...).
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl ConfigError {
    /// The error of `field`.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The same error with its field under `section` (`model` makes
    /// `num_classes` into `model.num_classes`).
    #[must_use]
    pub fn within(mut self, section: &str) -> Self {
        self.field = if self.field.is_empty() {
            section.to_string()
        } else {
            format!("{section}.{}", self.field)
        };
        self
    }

    /// Panics with `module: reason`: what `init` does with an invalid
    /// config.
    pub fn panic_in(&self, module: &str) -> ! {
        panic!("{module}: {}", self.reason)
    }
}

/// `Ok` when `ok` holds, else the error of `field` with `reason`.
///
/// # Errors
/// When `ok` is false.
pub fn ensure(ok: bool, field: &str, reason: impl Into<String>) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::new(field, reason))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_their_field_under_its_section() {
        assert_eq!(ensure(true, "width", "never"), Ok(()));
        let e = ensure(false, "width", "3 must be at least 8").unwrap_err();
        assert_eq!(e.to_string(), "config width: 3 must be at least 8");
        let e = e.within("input");
        assert_eq!(e.field, "input.width");
        assert_eq!(ConfigError::new("", "bad").within("model").field, "model");
    }

    #[test]
    #[should_panic(expected = "Rrb: channels must be positive")]
    fn init_panics_with_the_module_and_reason() {
        ConfigError::new("channels", "channels must be positive").panic_in("Rrb");
    }
}
