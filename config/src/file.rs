//! TOML files whose every error names the file and the key: the scenario files, vcan-sim's
//! configuration, and scarad's.

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// A bad value: the dotted key and what is wrong with it.
pub type BadKey = (&'static str, String);

/// A file's contents that can check themselves.
pub trait Validated: DeserializeOwned {
    /// Checks every value; on failure, the dotted key and what is wrong.
    fn validate(&self) -> Result<(), BadKey>;
}

/// Why a file could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FileError {
    /// The file could not be read.
    #[error("{file}: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Malformed TOML, an unknown key, a missing key or a value of the wrong type.
    #[error("{file}: {source}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// toml's message: it quotes the line and names the key.
        source: Box<toml::de::Error>,
    },
    /// A value is well-formed but not usable.
    #[error("{file}: `{key}`: {message}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// The offending key, dotted (`controller.kp_per_s2`).
        key: &'static str,
        /// What is wrong with it.
        message: String,
    },
}

impl FileError {
    /// An unusable value in `file`.
    pub fn invalid(file: &Path, (key, message): BadKey) -> FileError {
        FileError::Invalid { file: file.into(), key, message }
    }
}

/// Parses and validates `text`; `file` names it in errors.
pub fn parse<T: Validated>(text: &str, file: &Path) -> Result<T, FileError> {
    let value: T = toml::from_str(text).map_err(|e| FileError::Parse { file: file.into(), source: Box::new(e) })?;
    value.validate().map_err(|bad| FileError::invalid(file, bad))?;
    Ok(value)
}

/// Reads, parses and validates a file.
pub fn load<T: Validated>(file: &Path) -> Result<T, FileError> {
    let text = std::fs::read_to_string(file).map_err(|source| FileError::Read { file: file.into(), source })?;
    parse(&text, file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::positive;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Rate {
        rate_hz: f64,
    }

    impl Validated for Rate {
        fn validate(&self) -> Result<(), BadKey> {
            positive("rate_hz", &[self.rate_hz])
        }
    }

    fn error(text: &str) -> String {
        parse::<Rate>(text, Path::new("f.toml")).unwrap_err().to_string()
    }

    #[test]
    fn every_error_names_the_file_and_the_key() {
        assert_eq!(parse::<Rate>("rate_hz = 2.0", Path::new("f.toml")).unwrap().rate_hz, 2.0);
        let unknown = error("rate_hz = 2.0\nrat_hz = 1.0");
        assert!(unknown.starts_with("f.toml: ") && unknown.contains("rat_hz"), "{unknown}");
        let wrong_type = error("rate_hz = \"fast\"");
        assert!(wrong_type.starts_with("f.toml: ") && wrong_type.contains("rate_hz"), "{wrong_type}");
        assert_eq!(error("rate_hz = -1.0"), "f.toml: `rate_hz`: must be positive and finite, got [-1.0]");
    }

    #[test]
    fn a_missing_file_is_named() {
        let e = load::<Rate>(Path::new("/nonexistent/f.toml")).unwrap_err();
        assert!(matches!(e, FileError::Read { .. }) && e.to_string().starts_with("/nonexistent/f.toml: "), "{e}");
    }
}
