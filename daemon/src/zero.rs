//! Taught zeros of absolute encoders (`scaractl zero`): `zero.toml` in the state directory,
//! written when a zero is taught and applied when scarad next starts, in place of
//! `drives.offset_counts`.
//!
//! A zero is the encoder count at 0°, and it is only true for the encoder and gear it was taught
//! on: each entry keeps the drive's node, counts per revolution, gear ratio and direction, and
//! scarad refuses to start when they are no longer the configuration's (a zero applied to
//! another scale puts every joint angle somewhere else).

use crate::config::{Config, DirectionName};
use anyhow::{bail, Context};
use scarad_drivers::cia402::PositionScale;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The file's name in the state directory.
pub const ZERO_FILE: &str = "zero.toml";

/// One joint's taught zero.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct JointZero {
    /// The encoder count at 0°.
    pub offset_counts: i32,
    /// The encoder count the joint was at when taught.
    pub raw_counts: i32,
    /// The angle it was taught to be there (degrees).
    pub at_deg: f64,
    /// The drive it was taught on.
    pub node: u8,
    /// The scale it was taught under: counts per motor revolution ...
    pub counts_per_rev: u32,
    /// ... gear ratio ...
    pub gear_ratio: f64,
    /// ... and direction.
    pub direction: DirectionName,
    /// When (seconds since the Unix epoch).
    pub taught_unix_s: u64,
}

/// `zero.toml`: the joints that have a taught zero.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TaughtZeros {
    /// Joint 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint1: Option<JointZero>,
    /// Joint 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint2: Option<JointZero>,
}

impl TaughtZeros {
    /// Joint `j`'s (0 or 1).
    pub fn joint(&self, j: usize) -> Option<&JointZero> {
        [&self.joint1, &self.joint2][j].as_ref()
    }

    fn set(&mut self, j: usize, zero: JointZero) {
        *[&mut self.joint1, &mut self.joint2][j] = Some(zero);
    }

    /// The file in `directory`; none taught when it does not exist.
    pub fn load(directory: &Path) -> anyhow::Result<TaughtZeros> {
        let file = directory.join(ZERO_FILE);
        match std::fs::read_to_string(&file) {
            Ok(text) => toml::from_str(&text).with_context(|| format!("{}: not a zero file", file.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(TaughtZeros::default()),
            Err(e) => Err(e).with_context(|| format!("reading {}", file.display())),
        }
    }

    /// Writes the file into `directory` whole or not at all (a temporary file renamed over it).
    fn store(&self, directory: &Path) -> anyhow::Result<PathBuf> {
        let file = directory.join(ZERO_FILE);
        let text = format!(
            "# Taught by `scaractl zero`; applied when scarad starts, in place of drives.offset_counts.\n{}",
            toml::to_string(self).context("the zero file as TOML")?
        );
        let mut temporary = tempfile::NamedTempFile::new_in(directory)
            .with_context(|| format!("creating a file in the state directory {}", directory.display()))?;
        temporary.write_all(text.as_bytes()).and_then(|()| temporary.as_file().sync_all()).context("writing")?;
        temporary.persist(&file).with_context(|| format!("replacing {}", file.display()))?;
        Ok(file)
    }
}

/// Joint `j`'s position scale as `config` has it, and what a zero must have been taught under.
fn scale(config: &Config, j: usize) -> anyhow::Result<(PositionScale, (u8, u32, f64, DirectionName))> {
    let d = &config.drives;
    let scale = d.position_scale(j)?;
    Ok((scale, (d.nodes[j], d.counts_per_rev[j], d.gear_ratio[j], d.direction[j])))
}

/// Applies the zeros taught in `config`'s state directory to its `drives.offset_counts`, after
/// checking that each was taught on the drive and scale the configuration has. Returns them.
pub fn apply(config: &mut Config) -> anyhow::Result<TaughtZeros> {
    let Some(directory) = config.state.as_ref().map(|s| s.directory.clone()) else {
        return Ok(TaughtZeros::default());
    };
    let zeros = TaughtZeros::load(&directory)?;
    for j in 0..2 {
        let Some(zero) = zeros.joint(j) else { continue };
        let (_, now) = scale(config, j)?;
        let taught = (zero.node, zero.counts_per_rev, zero.gear_ratio, zero.direction);
        if taught != now {
            bail!(
                "{}: joint {}'s zero was taught on node {}, {} counts per revolution, gear {}, {:?}; the \
                 configuration has node {}, {} counts per revolution, gear {}, {:?}: teach it again \
                 (`scaractl zero`) or remove [joint{}] from the file",
                directory.join(ZERO_FILE).display(),
                j + 1,
                taught.0,
                taught.1,
                taught.2,
                taught.3,
                now.0,
                now.1,
                now.2,
                now.3,
                j + 1
            );
        }
        config.drives.offset_counts[j] = zero.offset_counts;
    }
    Ok(zeros)
}

/// Teaches joint `j`'s zero: the encoder, at `raw_counts` now, is at `at_deg`. Stores it for
/// the next start (the running daemon keeps its zero); returns it and the file it is in.
pub fn teach(config: &Config, j: usize, raw_counts: i32, at_deg: f64) -> anyhow::Result<(JointZero, PathBuf)> {
    let Some(state) = &config.state else {
        bail!("no state directory is configured (`[state] directory`): there is nowhere to keep a zero")
    };
    if !(at_deg.is_finite() && at_deg.abs() <= 360.0) {
        bail!("--at {at_deg}° is not an angle in [-360, 360]");
    }
    let (scale, (node, counts_per_rev, gear_ratio, direction)) = scale(config, j)?;
    let offset_counts = scale.offset_for(raw_counts, at_deg.to_radians()).context("the zero offset")?;
    let taught_unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let zero =
        JointZero { offset_counts, raw_counts, at_deg, node, counts_per_rev, gear_ratio, direction, taught_unix_s };
    let mut zeros = TaughtZeros::load(&state.directory)?;
    zeros.set(j, zero);
    let file = zeros.store(&state.directory)?;
    Ok((zero, file))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::StateSection;

    fn config(state: &Path) -> Config {
        let text = include_str!("../../systemd/scarad.toml");
        let mut config = Config::parse(text, Path::new("scarad.toml")).unwrap();
        config.state = Some(StateSection { directory: state.into() });
        config
    }

    #[test]
    fn a_taught_zero_reads_its_angle_at_its_count_once_applied() {
        let dir = tempfile::tempdir().unwrap();
        let (taught, file) = teach(&config(dir.path()), 1, -40_000, -90.0).unwrap();
        assert_eq!(file, dir.path().join(ZERO_FILE));
        let mut applied = config(dir.path());
        let zeros = apply(&mut applied).unwrap();
        assert_eq!(zeros.joint(1), Some(&taught));
        assert!(zeros.joint(0).is_none(), "joint 1 keeps its configured zero");
        assert_eq!(applied.drives.offset_counts[0], config(dir.path()).drives.offset_counts[0]);
        let (scale, _) = scale(&applied, 1).unwrap();
        let count = std::f64::consts::TAU / scale.counts_per_joint_rev();
        assert!((scale.to_rad(-40_000) - (-90f64).to_radians()).abs() <= 0.5 * count);
        // Teaching the other joint keeps this one.
        teach(&config(dir.path()), 0, 5, 10.0).unwrap();
        let zeros = TaughtZeros::load(dir.path()).unwrap();
        assert_eq!((zeros.joint(1), zeros.joint(0).map(|z| z.raw_counts)), (Some(&taught), Some(5)));
    }

    #[test]
    fn a_zero_taught_under_another_scale_or_a_broken_file_stops_the_start() {
        let dir = tempfile::tempdir().unwrap();
        teach(&config(dir.path()), 0, 1000, 45.0).unwrap();
        let mut geared = config(dir.path());
        geared.drives.gear_ratio[0] = 2.0;
        let e = format!("{:#}", apply(&mut geared).unwrap_err());
        assert!(e.contains("zero.toml: joint 1's zero was taught on node 1") && e.contains("gear 2"), "{e}");
        let mut reversed = config(dir.path());
        reversed.drives.direction[0] = DirectionName::Reversed;
        assert!(apply(&mut reversed).is_err());

        std::fs::write(dir.path().join(ZERO_FILE), "[joint1]\noffset_counts = \"many\"\n").unwrap();
        let e = format!("{:#}", apply(&mut config(dir.path())).unwrap_err());
        assert!(e.contains("zero.toml: not a zero file") && e.contains("offset_counts"), "{e}");
    }

    #[test]
    fn bad_angles_and_no_state_directory_are_refused_and_write_nothing() {
        let dir = tempfile::tempdir().unwrap();
        for bad in [f64::NAN, f64::INFINITY, 361.0] {
            assert!(teach(&config(dir.path()), 0, 0, bad).is_err(), "{bad}");
        }
        assert!(!dir.path().join(ZERO_FILE).exists());
        let mut stateless = config(dir.path());
        stateless.state = None;
        let e = teach(&stateless, 0, 0, 1.0).unwrap_err().to_string();
        assert!(e.contains("no state directory is configured (`[state] directory`)"), "{e}");
        assert_eq!(apply(&mut stateless).unwrap(), TaughtZeros::default());
    }
}
