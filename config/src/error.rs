use std::fmt;
use std::path::PathBuf;

/// One out-of-range or inconsistent value.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Dotted key, e.g. `tracking.smoothing_alpha`.
    pub key: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read: {message}", file.display())]
    Read { file: PathBuf, message: String },
    #[error("{}: {message}", file.display())]
    Parse { file: PathBuf, message: String },
    #[error("{}: invalid configuration:\n{}", file.display(), list(errors))]
    Invalid { file: PathBuf, errors: Vec<FieldError> },
}

fn list(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(|e| format!("  {}: {}", e.key, e.message))
        .collect::<Vec<_>>()
        .join("\n")
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

/// Collects range errors.
#[derive(Debug, Default)]
pub struct Validator {
    errors: Vec<FieldError>,
}

impl Validator {
    pub fn fail(&mut self, key: &str, message: &str) {
        self.errors.push(FieldError {
            key: key.into(),
            message: message.into(),
        });
    }

    /// `lo <= x <= hi`, and finite.
    pub fn range_f64(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.fail(key, &format!("must be between {lo} and {hi}; got {x}"));
        }
    }

    /// `lo < x <= hi`, and finite.
    pub fn range_f64_open_low(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x > lo && x <= hi) {
            self.fail(
                key,
                &format!("must be greater than {lo} and at most {hi}; got {x}"),
            );
        }
    }

    pub fn range_u64(&mut self, key: &str, x: u64, lo: u64, hi: u64) {
        if x < lo || x > hi {
            self.fail(key, &format!("must be between {lo} and {hi}; got {x}"));
        }
    }

    pub fn range_usize(&mut self, key: &str, x: usize, lo: usize, hi: usize) {
        self.range_u64(key, x as u64, lo as u64, hi as u64);
    }

    pub fn range_u32(&mut self, key: &str, x: u32, lo: u32, hi: u32) {
        self.range_u64(key, x as u64, lo as u64, hi as u64);
    }

    pub fn finite(&mut self, key: &str, xs: &[f64]) {
        if xs.iter().any(|x| !x.is_finite()) {
            self.fail(key, &format!("must be finite numbers; got {xs:?}"));
        }
    }

    pub fn one_of(&mut self, key: &str, x: &str, allowed: &[&str]) {
        if !allowed.contains(&x) {
            self.fail(key, &format!("must be one of {allowed:?}; got {x:?}"));
        }
    }

    pub fn finish(self) -> Result<(), Vec<FieldError>> {
        if self.errors.is_empty() {
            Ok(())
        } else {
            Err(self.errors)
        }
    }
}
