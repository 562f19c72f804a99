//! `scaractl`'s command line and the checks clap cannot express, in the library so that the
//! man page and shell completions are generated from the same definition (`scarad-packaging`).
// clap makes every doc comment here help text (and the man pages): the types and fields
// that carry none are plumbing the help must not show, and a `[path]` there is a TOML table
// for the operator, not a link.
#![allow(missing_docs, rustdoc::broken_intra_doc_links)]

use crate::config::{SdoType, DAEMON_MODES};
use crate::protocol::JogSpaceName;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::error::ErrorKind;
use clap::{Args, CommandFactory, Parser, Subcommand};
use scarad_control::Mode;
use std::path::PathBuf;
use std::time::Duration;

const AFTER_HELP: &str = "\
Examples:
  scaractl enable                          drives on: the arm holds where it is
  scaractl move --xy 0.45,0.3              to a tip position (m); waits until it is there
  scaractl line 0.5,0.1 --speed 0.5        a straight line of the tip from where it is
  scaractl path examples/paper-line.toml   a scenario's path and speed profile
  scaractl run examples/rounded-square.ngc a G-code program, checked whole before it moves
  scaractl jog --joint 1 --velocity 10     turn joint 1 at 10 °/s until Ctrl-C
  scaractl record start --name run.csv     ... then `scaractl record stop`
  scaractl plot /var/lib/scarad/recordings/run.csv --out plots
  scaractl identify --joint 2 --at 0,90 --out ident --write-config

Ctrl-C while move, line, path, run or jog waits stops the arm (controlled stop).
Exit status: 0 done; 1 the daemon refused, or the motion did not end holding; 2 bad command
line, or no daemon at the socket; 130 interrupted.";

#[derive(Parser)]
#[command(
    name = "scaractl",
    version,
    about = "Command the scarad SCARA arm daemon through its control socket",
    after_help = AFTER_HELP
)]
pub struct Cli {
    /// The daemon's control socket [default: $SCARAD_SOCKET, else /run/scarad/scarad.sock]
    #[arg(long, global = true, value_name = "PATH", help_heading = "Global options")]
    pub socket: Option<PathBuf>,
    /// Print JSON: the result, or the status document once a command that waits is done
    #[arg(long, global = true, help_heading = "Global options")]
    pub json: bool,
    /// Joint angles in radians (rad, rad/s) instead of degrees, in what scaractl reads and
    /// prints (JSON documents are always in the protocol's units)
    #[arg(long, global = true, help_heading = "Global options")]
    pub rad: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// The arm's state, fault, position, drives, cycle timing and recording
    Status,
    /// Follow the status, one line per update, until Ctrl-C; or chosen signals (--signals)
    Watch {
        /// Updates per second (1 to 100)
        #[arg(long, value_name = "HZ", default_value_t = 10.0, value_parser = rate_hz)]
        rate: f64,
        /// Show these signals instead (the names of `plot --signals`, e.g. q1,qd1,tau1,dhat1):
        /// on a terminal, each with its value and a sparkline of its last seconds; otherwise one
        /// line of values per update
        #[arg(long, value_name = "NAME,…", value_delimiter = ',')]
        signals: Option<Vec<String>>,
    },
    /// Enable the drives; the arm then holds where it is
    Enable,
    /// Disable the drives: torque off
    Disable,
    /// Bring the current motion or jog to a controlled stop
    Stop,
    /// Emergency stop: torque off at once, latched until `reset`
    Estop,
    /// Clear a latched fault or e-stop once its stop has ended; the arm is then disabled (or still
    /// holding, after a controlled stop that holds)
    Reset,
    /// Home the joints whose drives home them (drives.homing), from disabled; waits until done
    #[command(long_about = "Home the joints of drives.homing (incremental encoders): their drives search their home
switch and index pulse by the configured method, one joint after the other, the arm disabled
before and after. Until the joints are homed scarad does not enable the arm. Ctrl-C or
`scaractl stop` ends a homing; a homing that fails is a fault.")]
    Home,
    /// Switch the controller (while disabled or holding)
    Mode {
        /// lookahead (the default): PD with the disturbance observer, the path's speed scaled
        /// ahead to stay within the torque limits; proposed: the paper's acceleration modifier
        /// instead; pd-dob: PD with the disturbance observer; pd: PD only
        #[arg(value_parser = mode())]
        mode: Mode,
    },
    /// Jog one joint or the tip: continuous (--velocity) or by a step (--step)
    #[command(long_about = "Jog one joint (--joint J) or the tip (--cartesian).

--velocity jogs continuously, until --duration has passed or Ctrl-C, then stops the arm.
The jog is leased: scaractl renews it every third of --lease-ms, and if scaractl goes away
the daemon brings the arm to rest when the lease lapses.
--step moves by a fixed amount and waits until the arm holds again (unless --no-wait).")]
    Jog(JogArgs),
    /// Point-to-point move in joint space, to joint angles or a tip position
    Move(MoveArgs),
    /// A straight line of the tip from where it is to X,Y (m)
    Line(LineArgs),
    /// Follow a path file's path and speed profile ([path] and [profile]; the tip must be at its start)
    Path(PathArgs),
    /// Run a G-code program (.ngc) from where the tip is; waits until it ends
    #[command(long_about = "Run a G-code program: the LinuxCNC/RS-274 subset a 2-D arm needs. G0 (straight, at
--rapid-speed), G1 (line), G2/G3 (arc by I J or R), F (mm/min), G17 G21 G90 G91 G94,
G64 P (blend tolerance, mm) and G61 (exact stop), G4 P (dwell, s), M2/M30, N, ( ) and ;
comments. X and Y are the tip's position in millimetres, from the arm's base; the program
starts where the tip is, on the elbow the arm is on.

The daemon checks the whole program before the arm moves (every line read; every move inside
the workspace, the soft limits and the singularity margin; every feed within the speed
limits) and refuses it naming the line. Blended feed moves are one path the arm follows
without stopping; it stops at a G0, G4 or G61, a change of F or G64, and at a corner next to
an arc. While it runs, scaractl shows the step, line and the tip's deviation from the path;
Ctrl-C or `scaractl stop` stops the arm and ends the program.")]
    Run(RunArgs),
    /// Record telemetry (CSV, one row per control cycle) in the daemon's recording directory
    Record {
        #[command(subcommand)]
        action: RecordAction,
    },
    /// Plot a recording as SVG files (local: no daemon needed)
    #[command(long_about = "Plot the first line motion (`line` or `path`) of a recording as SVG files, and print
its metrics (deviation from the line, end error, arrival, saturation); or, with --signals,
time plots of the signals named, for any recording.

--out is a directory: plot writes path.svg (tip path), deviation.svg (deviation along the
path) and MODE-speed.svg, MODE-torque.svg into it, the plots of `scarad demo`.
With --path, the deviation is measured against the scenario's line, for its run duration,
as `scarad demo` does. Without it, against the recorded reference: the straight line from
its first to its last point, while the line motion lasts.")]
    Plot(PlotArgs),
    /// Commissioning: measure a joint's inertia M̂_ii by its frequency response
    #[command(long_about = "Measure joint N's nominal inertia M̂_ii from its frequency response, as the paper does
(its §2 and Fig. 2): the other joint holds under its normal stiff control, joint N gets a
multisine torque (Schroeder phases, one period per lower-edge cycle) under a weak position
loop and no DOB, and the response from the torque commanded to the encoder-difference
velocity is fitted with 1/(M s + B) plus Coulomb friction over the lines of good coherence.
It prints M̂, B, the Coulomb friction, the fit error, the band and the coherence.

Before anything moves the daemon refuses a band whose top is above a tenth of the cycle
rate, a duration with fewer than five periods of the lower edge, an amplitude over 60 % of
the torque limit, and an amplitude whose predicted excursion (amplitude over the configured
M̂ ω², summed over the lines, times 2) would leave the joint's soft limits (less 1°) or 80 %
of its following-error limit. Where the defaults do not fit, the band's lower edge is raised
until they do. If the joint nears those limits during the run it stops there and holds, and
scaractl says so.

--from-csv analyses a recording instead (`scaractl record` while an identification runs):
no daemon is needed; give the run's --band (it sets the excitation's period).")]
    Identify(IdentifyArgs),
    /// Service access: read or write an object of a drive by SDO, while the daemon runs
    #[command(long_about = "Read or write an object of one drive's object dictionary by SDO, through the daemon
(which owns the bus): the transfer runs beside the control cycle.

Reads are allowed in any state. A write takes the object's type from the drive's data sheet
(`drives.eds`) or --type (they must agree), and is refused on the objects scarad configures
itself (PDOs, heartbeats, modes, torque limits: change the configuration instead) and, while
any drive's power stage is on, on every object that could move the arm (all others but the
error history 0x1003:00 = 0).")]
    Sdo {
        #[command(subcommand)]
        action: SdoAction,
    },
    /// Teach a joint's absolute encoder its zero: the joint, at rest, is at --at degrees now
    #[command(
        long_about = "Teach joint N's absolute encoder its zero: the joint, at rest (disabled or holding), is at
--at degrees now. scarad keeps it in its state directory (`[state] directory`, zero.toml)
and applies it when it next starts, in place of drives.offset_counts; until then the zero in
use stays. `scaractl status` shows the encoders' counts and both zeros."
    )]
    Zero {
        /// The joint (1 or 2)
        #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
        joint: u8,
        /// Its angle where it is now (degrees; radians with --rad)
        #[arg(long, value_name = "ANGLE", allow_negative_numbers = true)]
        at: f64,
    },
}

#[derive(Subcommand)]
pub enum SdoAction {
    /// Read an object: prints its value (and bytes)
    Read {
        /// The drive's node id
        node: u8,
        /// The object's index (0x6041 or decimal)
        #[arg(value_parser = object_number::<u16>)]
        index: u16,
        /// The sub-index [default: 0]
        #[arg(value_parser = object_number::<u8>, default_value = "0")]
        sub: u8,
    },
    /// Write an integer to an object
    Write {
        /// The drive's node id
        node: u8,
        /// The object's index (0x2010 or decimal)
        #[arg(value_parser = object_number::<u16>)]
        index: u16,
        /// The sub-index
        #[arg(value_parser = object_number::<u8>)]
        sub: u8,
        /// The value (decimal, or 0x… hex)
        #[arg(value_parser = sdo_value, allow_negative_numbers = true)]
        value: i64,
        /// The object's type where the drive has no data sheet
        #[arg(long = "type", value_name = "TYPE", value_enum)]
        data_type: Option<SdoType>,
    },
}

/// An index or sub-index: hex with 0x, or decimal.
fn object_number<T: TryFrom<u64>>(s: &str) -> Result<T, String> {
    let n = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(hex) => u64::from_str_radix(hex, 16),
        None => s.parse(),
    }
    .map_err(|e| format!("`{s}`: {e}"))?;
    T::try_from(n).map_err(|_| format!("`{s}` is too large"))
}

/// A value: decimal (with a sign), or hex with 0x.
fn sdo_value(s: &str) -> Result<i64, String> {
    match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(hex) => i64::from_str_radix(hex, 16).map_err(|e| format!("`{s}`: {e}")),
        None => s.parse().map_err(|e| format!("`{s}`: {e}")),
    }
}

#[derive(Args)]
pub struct JogArgs {
    #[command(flatten)]
    space: JogSpace,
    #[command(flatten)]
    amount: JogAmount,
    /// Continuous jog: the lease (ms, 1 to 5000), renewed every third of it
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 300,
        value_parser = clap::value_parser!(u64).range(1..=5000),
        conflicts_with = "step"
    )]
    lease_ms: u64,
    /// Continuous jog: how long (s) [default: until Ctrl-C]
    #[arg(long, value_name = "S", value_parser = seconds, conflicts_with = "step")]
    duration: Option<Duration>,
    /// Step: return once the daemon accepted it
    #[arg(long, conflicts_with = "velocity")]
    no_wait: bool,
    /// Bring a joint that is outside its soft limits back inside (only that joint, only
    /// inwards); every other motion is refused until it is
    #[arg(long, requires = "joint", requires = "velocity")]
    recover: bool,
}

#[derive(Args)]
#[group(required = true, multiple = false)]
struct JogSpace {
    /// Jog joint J (1 or 2): --velocity DEG_S or --step DEG (rad/s, rad with --rad)
    #[arg(long, value_name = "J", value_parser = clap::value_parser!(u8).range(1..=2))]
    joint: Option<u8>,
    /// Jog the tip: --velocity VX,VY (m/s) or --step DX,DY (m)
    #[arg(long)]
    cartesian: bool,
}

#[derive(Args)]
#[group(required = true, multiple = false)]
struct JogAmount {
    /// Continuous jog at this velocity: °/s with --joint (rad/s with --rad), VX,VY (m/s) with
    /// --cartesian
    #[arg(long, value_name = "V", value_parser = one_or_two, allow_hyphen_values = true)]
    velocity: Option<Amount>,
    /// Move by this much: degrees with --joint (rad with --rad), DX,DY (m) with --cartesian
    #[arg(long, value_name = "D", value_parser = one_or_two, allow_hyphen_values = true)]
    step: Option<Amount>,
}

#[derive(Args)]
pub struct MoveArgs {
    #[command(flatten)]
    pub target: MoveTarget,
    /// Fraction (0, 1] of the joint speed and acceleration limits [default: 1]
    #[arg(long, value_name = "F", value_parser = number)]
    pub speed_scale: Option<f64>,
    #[command(flatten)]
    pub wait: Wait,
}

#[derive(Args)]
#[group(required = true, multiple = false)]
pub struct MoveTarget {
    /// Joint angles (degrees; radians with --rad)
    #[arg(long, value_name = "Q1,Q2", value_parser = pair, allow_hyphen_values = true)]
    pub joint: Option<[f64; 2]>,
    /// Tip position (m), reached on the current elbow
    #[arg(long, value_name = "X,Y", value_parser = pair, allow_hyphen_values = true)]
    pub xy: Option<[f64; 2]>,
}

#[derive(Args)]
pub struct LineArgs {
    /// End point of the tip (m)
    #[arg(value_name = "X,Y", value_parser = pair, allow_hyphen_values = true)]
    pub to: [f64; 2],
    /// Cruise speed (m/s) [default: half the tip speed limit]
    #[arg(long, value_name = "M_S", value_parser = number)]
    pub speed: Option<f64>,
    /// Acceleration (m/s²) [default: half the tip acceleration limit]
    #[arg(long, value_name = "M_S2", value_parser = number)]
    pub accel: Option<f64>,
    #[command(flatten)]
    pub wait: Wait,
}

#[derive(Args)]
pub struct PathArgs {
    /// A path file (TOML): its [path] and [profile] alone, or a whole scenario (e.g.
    /// examples/paper-line.toml)
    #[arg(value_name = "PATH.toml")]
    pub file: PathBuf,
    #[command(flatten)]
    pub wait: Wait,
}

#[derive(Args)]
pub struct RunArgs {
    /// The program (G-code text, e.g. examples/rounded-square.ngc)
    #[arg(value_name = "PROGRAM.ngc")]
    pub file: PathBuf,
    /// Tip speed of G0 moves (m/s) [default: half the tip speed limit]
    #[arg(long, value_name = "M_S", value_parser = positive_number)]
    pub rapid_speed: Option<f64>,
    /// Tip acceleration of every move (m/s²) [default: half the tip acceleration limit]
    #[arg(long, value_name = "M_S2", value_parser = positive_number)]
    pub accel: Option<f64>,
    /// Check and plan the program, and move nothing
    #[arg(long)]
    pub check: bool,
}

#[derive(Args)]
pub struct Wait {
    /// Return once the daemon accepted the motion, without waiting for it to end
    #[arg(long)]
    pub no_wait: bool,
}

#[derive(Subcommand)]
pub enum RecordAction {
    /// Start recording
    Start {
        /// File name in the recording directory, ending in .csv [default: scarad-UNIXTIME.csv]
        #[arg(long, value_name = "FILE.csv")]
        name: Option<String>,
        /// Stop by itself after this long (s, of the arm's time)
        #[arg(long, value_name = "S")]
        duration: Option<f64>,
        /// Keep one cycle in N (1 to 10000): at 1 kHz, 10 keeps 100 rows a second
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=10_000))]
        decimate: Option<u32>,
    },
    /// Stop recording; prints the file and its rows
    Stop,
}

#[derive(Args)]
pub struct PlotArgs {
    /// A recording (the CSV `scaractl record` writes)
    #[arg(value_name = "FILE.csv")]
    pub recording: PathBuf,
    /// Directory for the SVG files (created if missing)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Scenario whose line and run duration the recording is measured against
    #[arg(long, value_name = "SCENARIO.toml")]
    pub path: Option<PathBuf>,
    /// Torque limits drawn on the torque plots (N m) [default: the scenario's amplifier
    /// limits with --path, else the simulated arm's, 115,15]
    #[arg(long, value_name = "T1,T2", value_parser = pair, conflicts_with = "signals")]
    pub torque_limit_nm: Option<[f64; 2]>,
    /// Time plots of these signals instead, for any recording (a jog, a move, an
    /// identification): signals.svg in --out. q1 q2 qd1 qd2 q_est1 q_est2 q_set1 q_set2 (°, °/s),
    /// tau1 tau2 dhat1 dhat2 (N m), tip_x tip_y ref_x ref_y (m), ref_speed mod_speed (m/s),
    /// alpha, latency compute (µs), tip_mass (kg)
    #[arg(long, value_name = "NAME,…", value_delimiter = ',', conflicts_with = "path")]
    pub signals: Option<Vec<String>>,
}

#[derive(Args)]
pub struct IdentifyArgs {
    /// The joint to identify (1 or 2); the other holds
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(1..=2))]
    pub joint: u8,
    /// Peak excitation torque (N m) [default: half the joint's torque limit]
    #[arg(long, value_name = "NM", value_parser = number, conflicts_with = "from_csv")]
    pub amplitude: Option<f64>,
    /// The band (Hz), e.g. 2..40 [default: 2..40, the lower edge raised where the arm's limits need it]
    #[arg(long, value_name = "F1..F2", value_parser = band)]
    pub band: Option<[f64; 2]>,
    /// How long to excite (s) [default: 10]
    #[arg(long, value_name = "S", value_parser = number, conflicts_with = "from_csv")]
    pub duration: Option<f64>,
    /// First move to these joint angles (degrees, e.g. 0,90; radians with --rad)
    #[arg(long, value_name = "A1,A2", value_parser = pair, allow_hyphen_values = true, conflicts_with = "from_csv")]
    pub at: Option<[f64; 2]>,
    /// Write the Bode plot (SVG, measured response and fit) and the data (CSV) into this directory
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Set the measured M̂ as the joint's controller.nominal_inertia_kgm2 in --config, keeping
    /// its comments and other keys (the daemon uses it once restarted)
    #[arg(long)]
    pub write_config: bool,
    /// The daemon's configuration file, for --write-config
    #[arg(long, value_name = "FILE", default_value = "/etc/scarad/scarad.toml")]
    pub config: PathBuf,
    /// Analyse this recording (`scaractl record`) of an identification instead of running one
    #[arg(long, value_name = "FILE.csv")]
    pub from_csv: Option<PathBuf>,
    /// --from-csv: control periods between a torque command and the drive applying it (1 for
    /// synchronous RPDOs, the default configuration; 0 for asynchronous)
    #[arg(long, value_name = "CYCLES", default_value_t = 1, requires = "from_csv")]
    pub delay_cycles: u32,
}

/// A number or a pair of numbers, for jogs of a joint or the tip.
#[derive(Debug, Clone, Copy)]
enum Amount {
    One(f64),
    Two([f64; 2]),
}

fn number(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("`{text}` is not a finite number")),
    }
}

fn numbers(text: &str) -> Result<Vec<f64>, String> {
    text.split(',').map(number).collect()
}

fn pair(text: &str) -> Result<[f64; 2], String> {
    match numbers(text)?[..] {
        [a, b] => Ok([a, b]),
        _ => Err("expected two numbers separated by a comma, e.g. 0.45,0.3".into()),
    }
}

fn band(text: &str) -> Result<[f64; 2], String> {
    match text.split_once("..") {
        Some((low, high)) => Ok([number(low)?, number(high)?]),
        None => Err("expected a band F1..F2 in Hz, e.g. 2..40".into()),
    }
}

fn one_or_two(text: &str) -> Result<Amount, String> {
    match numbers(text)?[..] {
        [a] => Ok(Amount::One(a)),
        [a, b] => Ok(Amount::Two([a, b])),
        _ => Err("expected one number (joint) or two separated by a comma (cartesian)".into()),
    }
}

fn seconds(text: &str) -> Result<Duration, String> {
    match number(text)? {
        v if v > 0.0 => Duration::try_from_secs_f64(v).map_err(|e| e.to_string()),
        _ => Err("must be positive".into()),
    }
}

fn positive_number(text: &str) -> Result<f64, String> {
    number(text).and_then(|v| if v > 0.0 { Ok(v) } else { Err("must be positive".into()) })
}

fn rate_hz(text: &str) -> Result<f64, String> {
    number(text).and_then(|v| if (1.0..=100.0).contains(&v) { Ok(v) } else { Err("must be in 1..=100".into()) })
}

/// The modes the daemon runs, by name.
fn mode() -> impl TypedValueParser<Value = Mode> {
    PossibleValuesParser::new(DAEMON_MODES.map(|m| m.name())).try_map(|name| name.parse::<Mode>())
}

/// A jog, checked against its space.
pub enum Jog {
    Continuous { space: JogSpaceName, velocity: [f64; 2], lease_ms: u64, duration: Option<Duration>, recover: bool },
    Step { space: JogSpaceName, increment: [f64; 2], wait: Wait },
}

impl JogArgs {
    /// The jog, in the protocol's units: a joint's in rad/s or rad, read as degrees unless
    /// `rad`.
    pub fn resolve(self, rad: bool) -> Result<Jog, clap::Error> {
        let to_rad = |v: f64| if rad { v } else { v.to_radians() };
        let (flag, amount) = match (self.amount.velocity, self.amount.step) {
            (Some(v), _) => ("--velocity", v),
            (None, Some(d)) => ("--step", d),
            (None, None) => return Err(usage_error("jog", "give --velocity or --step".into())),
        };
        let (space, vector) = match (self.space.joint, amount) {
            (Some(j), Amount::One(v)) => {
                (JogSpaceName::Joint, if j == 1 { [to_rad(v), 0.0] } else { [0.0, to_rad(v)] })
            }
            (None, Amount::Two(v)) => (JogSpaceName::Cartesian, v),
            (Some(_), Amount::Two(_)) => {
                return Err(usage_error(
                    "jog",
                    format!("{flag} takes one number with --joint (°/s or °; rad/s or rad with --rad)"),
                ))
            }
            (None, Amount::One(_)) => {
                return Err(usage_error("jog", format!("{flag} takes two numbers X,Y with --cartesian (m/s or m)")))
            }
        };
        Ok(match self.amount.velocity {
            Some(_) => Jog::Continuous {
                space,
                velocity: vector,
                lease_ms: self.lease_ms,
                duration: self.duration,
                recover: self.recover,
            },
            None => Jog::Step { space, increment: vector, wait: Wait { no_wait: self.no_wait } },
        })
    }
}

/// A command line clap accepted but that does not make sense, as clap reports its own.
pub fn usage_error(subcommand: &str, message: String) -> clap::Error {
    let mut command = Cli::command();
    command.build();
    match command.find_subcommand_mut(subcommand) {
        Some(sub) => sub.error(ErrorKind::ArgumentConflict, message),
        None => command.error(ErrorKind::ArgumentConflict, message),
    }
}
