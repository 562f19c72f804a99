//! A path to follow and its speed profile: `[path]` and `[profile]` alone (what `scaractl path`
//! needs), or a whole scenario, whose other sections are then checked as a scenario's.

use crate::{positive, BadKey, FileError, ProfileSection, Scenario, Validated};
use scarad_control::PathSpec;
use serde::Deserialize;
use std::path::Path;

/// `[path]` and `[profile]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathFile {
    /// The geometric path (`kind` = line, arc or polyline) and its elbow.
    pub path: PathSpec,
    /// The speed profile along it.
    pub profile: ProfileSection,
}

impl Validated for PathFile {
    fn validate(&self) -> Result<(), BadKey> {
        self.path.build().map_err(|e| ("path", e.to_string()))?;
        positive("profile.speed_m_s", &[self.profile.speed_m_s])?;
        positive("profile.accel_m_s2", &[self.profile.accel_m_s2])
    }
}

impl PathFile {
    /// Reads `file`: a path file, or a scenario (a file with any section but `[path]` and
    /// `[profile]` is read as one, and must be a whole one).
    pub fn load(file: &Path) -> Result<PathFile, FileError> {
        let text = std::fs::read_to_string(file).map_err(|source| FileError::Read { file: file.into(), source })?;
        let table: toml::Table =
            text.parse().map_err(|e| FileError::Parse { file: file.into(), source: Box::new(e) })?;
        if table.keys().all(|k| k == "path" || k == "profile") {
            return crate::parse(&text, file);
        }
        let scenario = Scenario::parse(&text, file)?;
        Ok(PathFile { path: scenario.path, profile: scenario.profile })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LINE: &str = "[path]\nkind = \"line\"\nelbow = \"up\"\nstart_m = [0.4, 0.4]\ndirection = [18.0, -80.0]\n\
                        length_m = 0.8\n\n[profile]\nspeed_m_s = 2.0\naccel_m_s2 = 82.0\n";

    fn load(text: &str) -> Result<PathFile, FileError> {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("path.toml");
        std::fs::write(&file, text).unwrap();
        PathFile::load(&file)
    }

    #[test]
    fn a_path_and_its_profile_alone_or_in_a_scenario() {
        let alone = load(LINE).unwrap();
        assert_eq!((alone.profile.speed_m_s, alone.path.length_m), (2.0, Some(0.8)));
        let scenario = include_str!("../../examples/paper-line.toml");
        assert_eq!(load(scenario).unwrap(), alone, "the paper's line, as its scenario has it");
    }

    #[test]
    fn a_bad_path_file_names_the_key_and_a_partial_scenario_is_refused_as_one() {
        let e = load(&LINE.replace("speed_m_s = 2.0", "speed_m_s = -2.0")).unwrap_err().to_string();
        assert!(e.contains("`profile.speed_m_s`"), "{e}");
        let e = load(&LINE.replace("length_m = 0.8", "length_m = 0.0")).unwrap_err().to_string();
        assert!(e.contains("`path`: line length (m)"), "{e}");
        let e = load(&LINE.replace("elbow = \"up\"\n", "")).unwrap_err().to_string();
        assert!(e.contains("missing field `elbow`"), "{e}");
        let e = load(&format!("name = \"x\"\n{LINE}")).unwrap_err().to_string();
        assert!(e.contains("missing field `controller`"), "{e}");
    }
}
