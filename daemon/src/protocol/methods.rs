//! Every method's params, each tied to its name and reply by [`Method`], and the replies that
//! are not documents of their own.

use super::{Method, Status};
use crate::config::SdoType;
use crate::identify::IdentifyReport;
use scarad_config::{PathFile, Scenario};
use scarad_control::{Mode, PathSpec};
use serde::de::IgnoredAny;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::PathBuf;

/// The reply of a method that answers only that it was done: `{}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
pub struct Done {}

/// Every method: its params' type, its name, and its reply's type.
macro_rules! methods {
    ($($params:ty = $name:literal => $reply:ty;)*) => {$(
        impl Method for $params {
            const NAME: &'static str = $name;
            type Reply = $reply;
        }
    )*};
}

methods! {
    GetStatus = "status" => Status;
    Enable = "enable" => Done;
    Disable = "disable" => Done;
    Stop = "stop" => Done;
    EStop = "estop" => Done;
    Reset = "reset" => Done;
    SetModeParams = "set_mode" => Done;
    MoveParams = "move" => Done;
    LineParams = "line" => Done;
    PathParams = "path" => Done;
    JogParams = "jog" => Done;
    IdentifyParams = "identify" => IdentifyReport;
    RecordParams = "record" => Recording;
    SubscribeParams = "subscribe" => Status;
    SdoReadParams = "sdo_read" => SdoValue;
    SdoWriteParams = "sdo_write" => Done;
    ZeroParams = "zero" => TaughtZero;
    Home = "home" => Done;
    RunParams = "run" => ProgramPlan;
    PlanIdentify = "identify_plan" => IdentifyPlan;
}

/// Declares the params of the methods that take none. Their requests carry `{}`; the daemon
/// reads nothing from what a client sends there, as it never has, so any params are accepted.
macro_rules! without_params {
    ($($(#[doc = $doc:literal])* $name:ident;)*) => {$(
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
        #[serde(from = "IgnoredAny")]
        pub struct $name {}

        impl From<IgnoredAny> for $name {
            fn from(_: IgnoredAny) -> Self {
                $name {}
            }
        }
    )*};
}

without_params! {
    /// `status`: the status document.
    GetStatus;
    /// `enable`: enable the drives and hold.
    Enable;
    /// `disable`: disable the drives (torque off).
    Disable;
    /// `stop`: a controlled stop of the motion or jog.
    Stop;
    /// `estop`: emergency stop, torque off, latched until `reset`.
    EStop;
    /// `reset`: clear a latched fault or e-stop (to disabled).
    Reset;
    /// `home`: the drives home the joints of `drives.homing`, one after the other, from
    /// disabled; the state is `homing` until they are done (`stop` ends it).
    Home;
}

/// A key a client may leave out but not set to `null` (the daemon has refused `null` there
/// since the key had a default): present, it must hold a `T`.
fn given<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// `set_mode`: switch the controller (only while disabled or holding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SetModeParams {
    /// The controller mode.
    pub mode: Mode,
}

/// `move`: a point-to-point move in joint space, from Holding; exactly one target.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MoveParams {
    /// Joint target (rad).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint: Option<[f64; 2]>,
    /// Joint target (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_deg: Option<[f64; 2]>,
    /// Cartesian target of the tip (m), reached by a joint-space move on the current elbow.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xy: Option<[f64; 2]>,
    /// Fraction of the joint speed and acceleration limits to use (0, 1]; default 1.
    #[serde(default, deserialize_with = "given", skip_serializing_if = "Option::is_none")]
    pub speed_scale: Option<f64>,
}

/// `line`: a straight line from the current tip position, from Holding.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LineParams {
    /// End point (m).
    pub to: [f64; 2],
    /// Cruise speed (m/s); default half the tip speed limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_m_s: Option<f64>,
    /// Acceleration (m/s²); default half the tip acceleration limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_m_s2: Option<f64>,
}

/// `path`: a path in the scenario format (`[path]` and `[profile]`), from Holding; it must
/// start where the tip is.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PathParams {
    /// The geometry and elbow, as a scenario's `[path]`.
    pub path: PathSpec,
    /// Cruise speed (m/s).
    pub speed_m_s: f64,
    /// Acceleration (m/s²).
    pub accel_m_s2: f64,
}

impl From<&Scenario> for PathParams {
    /// A scenario's `[path]` and `[profile]`.
    fn from(scenario: &Scenario) -> Self {
        PathParams::from(&PathFile { path: scenario.path.clone(), profile: scenario.profile })
    }
}

impl From<&PathFile> for PathParams {
    /// A path file's `[path]` and `[profile]` (`scaractl path` sends them).
    fn from(file: &PathFile) -> Self {
        PathParams { path: file.path.clone(), speed_m_s: file.profile.speed_m_s, accel_m_s2: file.profile.accel_m_s2 }
    }
}

/// `identify_plan`: what `identify` with these params would do, checked as `identify` checks
/// them; nothing moves.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(transparent)]
pub struct PlanIdentify(pub IdentifyParams);

/// The reply of `identify_plan`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct IdentifyPlan {
    /// The joint (1 or 2).
    pub joint: u8,
    /// The band (Hz), as adapted to the limits.
    pub band_hz: [f64; 2],
    /// How long it excites the joint (s).
    pub duration_s: f64,
    /// The excitation's peak torque (N m).
    pub peak_torque_nm: f64,
    /// The joint's largest excursion from where it is, on the configured inertia (degrees).
    pub excursion_bound_deg: f64,
    /// It ends early if the joint leaves this range (degrees).
    pub allowed_deg: [f64; 2],
}

/// `run`: a G-code program (`scarad_config::gcode`'s LinuxCNC subset), from Holding. The
/// daemon reads it from the tip's position, checks every move and plans every motion before
/// the arm moves, and answers when the first motion has started (or, with `check_only`,
/// without moving); `status.program` follows it to its end.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunParams {
    /// What the status and the log call it (the file's name), at most
    /// [`MAX_PROGRAM_NAME`](crate::program::MAX_PROGRAM_NAME) characters.
    pub name: String,
    /// The program's text.
    pub program: String,
    /// Tip speed of `G0` moves (m/s); default half the tip speed limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rapid_speed_m_s: Option<f64>,
    /// Tip acceleration of every move (m/s²); default half the tip acceleration limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_m_s2: Option<f64>,
    /// Check and plan the program, and move nothing.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub check_only: bool,
}

/// The reply of `run`: what the program makes the arm do.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct ProgramPlan {
    /// Motions (each from rest to rest) and dwells, in order.
    pub steps: usize,
    /// Of them, motions.
    pub motions: usize,
    /// Length of the tip's path, rapids included (m).
    pub length_m: f64,
    /// Time the dwells take (s).
    pub dwell_s: f64,
}

/// Jog space, as written in requests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JogSpaceName {
    /// Joint rates.
    Joint,
    /// Tip velocity.
    Cartesian,
}

/// `jog`: continuous (`velocity` with a `lease_ms` the client renews) or incremental
/// (`increment`, from Holding).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct JogParams {
    /// `joint` or `cartesian`.
    pub space: JogSpaceName,
    /// Continuous: velocity (rad/s per joint, or m/s in x and y).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f64; 2]>,
    /// Continuous: how long the jog lasts without a renewal (ms, 1 to 5000); default
    /// [`DEFAULT_LEASE_MS`](crate::requests::DEFAULT_LEASE_MS).
    #[serde(default, deserialize_with = "given", skip_serializing_if = "Option::is_none")]
    pub lease_ms: Option<u64>,
    /// Incremental: a relative move (rad per joint, or m in x and y).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub increment: Option<[f64; 2]>,
    /// A recovery jog (continuous, joint space): moves a joint that is outside its soft
    /// limits back inside, and nothing else; refused when every joint is inside.
    #[serde(default, deserialize_with = "given", skip_serializing_if = "Option::is_none")]
    pub recover: Option<bool>,
}

/// `identify`: an identification of one joint's inertia, from where the arm holds; the reply
/// comes when it has run.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifyParams {
    /// The joint to excite (1 or 2); the other holds.
    pub joint: u8,
    /// Peak excitation torque (N m); default half the joint's torque limit (less where the
    /// band is given and the predicted excursion would not fit inside the joint's limits).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amplitude_nm: Option<f64>,
    /// The band (Hz), its top at most a tenth of the cycle rate; default
    /// [`DEFAULT_BAND_HZ`](crate::requests::DEFAULT_BAND_HZ), its lower edge raised where the
    /// predicted excursion would not fit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band_hz: Option<[f64; 2]>,
    /// How long to excite (s); default [`DEFAULT_IDENTIFY_S`](crate::requests::DEFAULT_IDENTIFY_S).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
}

/// Start or stop a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordAction {
    /// Start writing one.
    Start,
    /// Stop and close it.
    Stop,
}

/// `record`: telemetry to a CSV file in the daemon's recording directory.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RecordParams {
    /// Start or stop.
    pub action: RecordAction,
    /// Start: a plain file name ending in `.csv`; default `scarad-UNIXTIME.csv`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Start: stop after this long (s, of the arm's time); default at `stop`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Start: keep one cycle in this many (1 to 10 000); default every cycle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decimate: Option<u32>,
}

impl RecordParams {
    /// Start recording into `name` (or the default), every cycle until `stop`.
    pub fn start(name: Option<String>) -> Self {
        RecordParams { action: RecordAction::Start, name, duration_s: None, decimate: None }
    }

    /// Stop recording.
    pub fn stop() -> Self {
        RecordParams { action: RecordAction::Stop, name: None, duration_s: None, decimate: None }
    }
}

/// The `record` reply: the file, and once stopped the rows it holds.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
pub struct Recording {
    /// The recording's path.
    pub file: PathBuf,
    /// Stop: rows written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rows: Option<u64>,
}

/// `subscribe`: a status document at `rate_hz` (1 to 100) until the client goes, each a
/// result line with the request's id.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SubscribeParams {
    /// Updates per second.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
}

fn default_rate_hz() -> f64 {
    10.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn a_scenarios_path_request_is_its_path_and_profile() {
        let text = include_str!("../../../examples/paper-line.toml");
        let scenario = Scenario::parse(text, Path::new("examples/paper-line.toml")).unwrap();
        let params = PathParams::from(&scenario);
        assert_eq!(params.path, scenario.path);
        assert_eq!((params.speed_m_s, params.accel_m_s2), (scenario.profile.speed_m_s, scenario.profile.accel_m_s2));
        let wire = serde_json::to_value(&params).unwrap();
        assert_eq!(serde_json::from_value::<PathParams>(wire).unwrap(), params);
    }

    #[test]
    fn every_method_has_its_own_name() {
        let names = [
            GetStatus::NAME,
            Enable::NAME,
            Disable::NAME,
            Stop::NAME,
            EStop::NAME,
            Reset::NAME,
            SetModeParams::NAME,
            MoveParams::NAME,
            LineParams::NAME,
            PathParams::NAME,
            JogParams::NAME,
            IdentifyParams::NAME,
            RecordParams::NAME,
            SubscribeParams::NAME,
        ];
        let distinct: std::collections::HashSet<&str> = names.into_iter().collect();
        assert_eq!(distinct.len(), names.len());
        assert_eq!((GetStatus::NAME, EStop::NAME, SetModeParams::NAME), ("status", "estop", "set_mode"));
    }
}

/// `sdo_read`: read an object of one drive (service access, in any state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SdoReadParams {
    /// The drive's node id.
    pub node: u8,
    /// The object's index.
    pub index: u16,
    /// Its sub-index.
    #[serde(default)]
    pub sub: u8,
}

/// `sdo_write`: write an integer to an object of one drive; refused on the objects scarad
/// configures, and while a drive is enabled on any that could move the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SdoWriteParams {
    /// The drive's node id.
    pub node: u8,
    /// The object's index.
    pub index: u16,
    /// Its sub-index.
    #[serde(default)]
    pub sub: u8,
    /// The value.
    pub value: i64,
    /// Its type; required where the drive has no data sheet, else it must be the data sheet's.
    #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
    pub data_type: Option<SdoType>,
}

/// `sdo_read`'s reply: the value as the drive sent it, and as its data sheet type reads.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
pub struct SdoValue {
    /// The drive's node id.
    pub node: u8,
    /// The object's index.
    pub index: u16,
    /// Its sub-index.
    pub sub: u8,
    /// The data sheet's type (`Unsigned(32)`, `VisibleString`, …), where there is a data sheet.
    #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
    pub data_type: Option<String>,
    /// The bytes in the order they came (little-endian), as hex.
    pub bytes: String,
    /// As an integer: for the integer types, or up to 4 bytes without a data sheet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<i64>,
    /// As text, for a VISIBLE_STRING.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
}

/// `zero`: teach a joint's absolute encoder its zero: the joint, at rest where it is, is at
/// `at_deg`. Kept in the state directory and applied when scarad next starts.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ZeroParams {
    /// The joint (1 or 2).
    pub joint: u8,
    /// Its angle where it is now (degrees).
    pub at_deg: f64,
}

/// `zero`'s reply.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct TaughtZero {
    /// The joint.
    pub joint: u8,
    /// The encoder count it is at.
    pub raw_counts: i32,
    /// The count at 0° from the next start on.
    pub offset_counts: i32,
    /// The count at 0° until then.
    pub offset_counts_now: i32,
    /// The file it is kept in.
    pub file: PathBuf,
}
