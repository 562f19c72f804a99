//! G-code programs (`run`): read from the tip's position, every move checked against the
//! workspace, the soft limits, the singularity margin and the speed limits, and every motion
//! planned, before the arm moves; then run step after step, each motion from rest.
//!
//! A program's feed moves that blend into one another (`G64`) are one path the look-ahead
//! follows without stopping. A motion ends at rest where the program ends it (`G0`, `G4`,
//! `G61`, a change of feed or tolerance) and also where its path cannot go on: at a corner
//! next to an arc (only corners between lines are blended), where the path reverses, and
//! where a path would have more than [`MAX_SEGMENTS`] segments.

use crate::messages::{ArmState, Command, Telemetry};
use crate::protocol::{ProgramPlan, ProgramState, RunParams};
use crate::requests::Validator;
use crate::server::Shared;
use scarad_config::{Motion as Moves, Program, ProgramStep};
use scarad_control::{Cartesian, Elbow, JointVector, Mode, Path, PathError, PathMotion, Segment, MAX_SEGMENTS};
use std::sync::Arc;
use std::time::Duration;

/// Longest program name (characters).
pub const MAX_PROGRAM_NAME: usize = 255;
/// Most steps (motions and dwells) a program may have: its planned motions are held in
/// memory, about 6 kB each.
pub const MAX_PROGRAM_STEPS: usize = 1000;

/// A program checked and planned, ready to run.
#[derive(Debug, Clone)]
pub struct PlannedProgram {
    /// Its name.
    pub name: String,
    /// Its steps, in order.
    pub steps: Vec<Planned>,
    /// What it does, in sum.
    pub plan: ProgramPlan,
}

/// One step of a planned program.
#[derive(Debug, Clone)]
pub enum Planned {
    /// A path motion from rest to rest.
    Motion {
        /// The motion, planned for the mode in force (boxed: a few kilobytes).
        motion: Box<PathMotion>,
        /// The source line of its first move.
        line: usize,
    },
    /// Standing still.
    Dwell {
        /// How long (s, controller time).
        duration_s: f64,
        /// Its source line.
        line: usize,
    },
}

impl Planned {
    /// Its source line.
    pub fn line(&self) -> usize {
        match *self {
            Planned::Motion { line, .. } | Planned::Dwell { line, .. } => line,
        }
    }
}

/// Reads, checks and plans `params`'s program for an arm at `from` (the joint setpoint, rad),
/// followed on its elbow there, for the controller in `mode`. The error names the line.
pub fn plan(
    validator: &Validator,
    params: &RunParams,
    from: &JointVector<2>,
    mode: Mode,
) -> Result<PlannedProgram, String> {
    let name = &params.name;
    if name.is_empty() || name.chars().count() > MAX_PROGRAM_NAME || name.chars().any(char::is_control) {
        return Err(format!("the program's name must be 1 to {MAX_PROGRAM_NAME} printable characters"));
    }
    validator.check_inside(from)?;
    let (tip_speed, tip_accel) = validator.tip_limits();
    let rapid_speed = params.rapid_speed_m_s.unwrap_or(0.5 * tip_speed);
    let accel = params.accel_m_s2.unwrap_or(0.5 * tip_accel);
    for (what, value, limit) in [("rapid_speed_m_s", rapid_speed, tip_speed), ("accel_m_s2", accel, tip_accel)] {
        if !(value > 0.0 && value <= limit) {
            return Err(format!("{what} {value} must be positive and at most the tip's limit {limit}"));
        }
    }
    let kinematics = validator.kinematics();
    let elbow = Elbow::of(from);
    let tip = kinematics.forward(from);
    let program = Program::parse(&params.program, [tip.x, tip.y]).map_err(|e| format!("{name}: {e}"))?;
    let mut steps = Vec::new();
    let mut plan = ProgramPlan { steps: 0, motions: 0, length_m: 0.0, dwell_s: 0.0 };
    let add = |step: Planned, steps: &mut Vec<Planned>| {
        if steps.len() == MAX_PROGRAM_STEPS {
            return Err(format!(
                "{name}: line {}: the program has more than {MAX_PROGRAM_STEPS} steps (motions from rest to rest, \
                 and dwells); split it",
                step.line()
            ));
        }
        steps.push(step);
        Ok(())
    };
    for step in &program.steps {
        match step {
            ProgramStep::Rapid { from_m, to_m, line } => {
                let (start, end) = (Cartesian::from(*from_m), Cartesian::from(*to_m));
                let path = Path::line(start, end - start, (end - start).norm())
                    .map_err(|e| format!("{name}: line {line}: {e}"))?;
                let at = |s: f64| at_line(*line, &path, s);
                let motion = validator
                    .plan_route(path, elbow, rapid_speed, accel, mode, &at)
                    .map_err(|e| format!("{name}: {e}"))?;
                plan.length_m += path.length_m();
                add(Planned::Motion { motion: Box::new(motion), line: *line }, &mut steps)?;
            }
            ProgramStep::Move(moves) => {
                let first = moves.pieces[0].line();
                if moves.speed_m_s > tip_speed {
                    return Err(format!(
                        "{name}: line {first}: the feed F{:.0} is {:.3} m/s, over the tip's speed limit {tip_speed} m/s",
                        moves.speed_m_s * 60e3,
                        moves.speed_m_s
                    ));
                }
                for chunk in paths(moves).map_err(|e| format!("{name}: {e}"))? {
                    let at = |s: f64| at_line(chunk.line_at(s), &chunk.path, s);
                    let motion = validator
                        .plan_route(chunk.path, elbow, moves.speed_m_s, accel, mode, &at)
                        .map_err(|e| format!("{name}: {e}"))?;
                    plan.length_m += chunk.path.length_m();
                    add(Planned::Motion { motion: Box::new(motion), line: chunk.lines[0] }, &mut steps)?;
                }
            }
            ProgramStep::Dwell { duration_s, line } => {
                plan.dwell_s += duration_s;
                add(Planned::Dwell { duration_s: *duration_s, line: *line }, &mut steps)?;
            }
        }
    }
    plan.steps = steps.len();
    plan.motions = steps.iter().filter(|s| matches!(s, Planned::Motion { .. })).count();
    Ok(PlannedProgram { name: name.clone(), steps, plan })
}

/// "line N: at (x, y) mm", for the point at `s` along `path`.
fn at_line(line: usize, path: &Path, s: f64) -> String {
    let p = path.at(s).position * 1e3;
    format!("line {line}: at ({:.1}, {:.1}) mm", p.x, p.y)
}

/// One path of a run of feed moves, with the pieces it is made of.
struct Chunk {
    path: Path,
    /// The pieces' segments, unblended, and their source lines.
    pieces: Vec<Segment>,
    lines: Vec<usize>,
}

impl Chunk {
    /// The source line of the piece nearest to the point at `s` along the path.
    fn line_at(&self, s: f64) -> usize {
        let p = self.path.at(s).position;
        let distance = |segment: &Segment| (segment.at(segment.nearest(&p)).position - p).norm();
        let nearest = self.pieces.iter().map(distance).enumerate().min_by(|a, b| a.1.total_cmp(&b.1));
        nearest.map_or(self.lines[0], |(i, _)| self.lines[i])
    }
}

/// A run of feed moves as the paths the arm follows, each from rest to rest: as long as
/// [`Path::blended`] takes them.
fn paths(moves: &Moves) -> Result<Vec<Chunk>, String> {
    let segments = moves.segments();
    let lines: Vec<usize> = moves.pieces.iter().map(|p| p.line()).collect();
    // Under G61 each piece ends at rest; the parser gives it a motion of its own.
    let (tolerance, longest) = match moves.blend_tolerance_m {
        Some(t) => (t, MAX_SEGMENTS),
        None => (f64::MIN_POSITIVE, 1),
    };
    let mut chunks = Vec::new();
    let mut start = 0;
    while start < segments.len() {
        let mut end = segments.len().min(start + longest);
        let path = loop {
            match Path::blended(&segments[start..end], tolerance) {
                Ok(path) => break path,
                // Stop at the corner; `k` ≥ 1 is the piece after it.
                Err(PathError::Corner(k) | PathError::Reversal(k)) => end = start + k,
                Err(PathError::TooManySegments(_)) if end > start + 1 => end -= 1,
                Err(PathError::Gap(k)) => {
                    return Err(format!(
                        "line {}: the arc ends more than {} µm from its programmed end, where line {} starts",
                        lines[start + k - 1],
                        scarad_control::JOIN_TOLERANCE_M * 1e6,
                        lines[start + k]
                    ))
                }
                Err(e) => return Err(format!("line {}: {e}", lines[start])),
            }
        };
        chunks.push(Chunk { path, pieces: segments[start..end].to_vec(), lines: lines[start..end].to_vec() });
        start = end;
    }
    Ok(chunks)
}

/// How often the runner looks at the telemetry.
const POLL: Duration = Duration::from_millis(5);

/// Runs a planned program to its end, or until a stop, a fault or a refusal ends it; the
/// program's status says where it is and how it ended.
pub async fn execute(shared: Arc<Shared>, program: PlannedProgram) {
    let (state, message) = match steps(&shared, &program).await {
        Ok(()) => (ProgramState::Completed, None),
        Err((state, message)) => (state, Some(message)),
    };
    shared.update_program(|p| {
        p.state = state;
        p.message.clone_from(&message);
    });
    match &message {
        None => tracing::info!("program {}: completed", program.name),
        Some(m) => tracing::warn!("program {}: {m}", program.name),
    }
}

/// Why a program ended early.
type Ended = (ProgramState, String);

async fn steps(shared: &Shared, program: &PlannedProgram) -> Result<(), Ended> {
    for (i, step) in program.steps.iter().enumerate() {
        let line = step.line();
        shared.update_program(|p| (p.step, p.line) = (i + 1, line));
        if shared.program_cancelled() {
            return Err(stopped(line));
        }
        match step {
            Planned::Motion { motion, .. } => {
                let start = Command::Start(scarad_control::Motion::Path(**motion));
                shared
                    .start_motion(start)
                    .await
                    .map_err(|e| (ProgramState::Failed, format!("line {line}: {}", e.message)))?;
                let mut stop_sent = false;
                loop {
                    tokio::time::sleep(POLL).await;
                    let t = latest(shared)?;
                    // No stop comes between the check above and this motion's start: on the
                    // runtime's one thread nothing else runs before the start is queued, and a
                    // later stop is queued behind it. But a stop whose command found the
                    // control thread's queue full ended the program and left the arm moving:
                    // it is stopped here.
                    if shared.program_cancelled() && t.state == ArmState::Moving && !stop_sent {
                        if let Err(e) = shared.command(Command::Stop).await {
                            tracing::warn!("program {}: stopping line {line}: {}", program.name, e.message);
                        }
                        stop_sent = true;
                    }
                    let deviation = shared.path_progress().map_or(0.0, |p| p.max_deviation_m);
                    shared.update_program(|p| p.max_deviation_m = p.max_deviation_m.max(deviation));
                    match t.state {
                        ArmState::Moving | ArmState::Stopping => {}
                        ArmState::Holding if shared.program_cancelled() => return Err(stopped(line)),
                        ArmState::Holding => break,
                        other => return Err(ended_by(other, line)),
                    }
                }
            }
            &Planned::Dwell { duration_s, .. } => {
                let started_s = latest(shared)?.t_s;
                loop {
                    tokio::time::sleep(POLL).await;
                    let t = latest(shared)?;
                    match t.state {
                        _ if shared.program_cancelled() => return Err(stopped(line)),
                        ArmState::Holding if t.t_s - started_s >= duration_s => break,
                        ArmState::Holding => {}
                        other => return Err(ended_by(other, line)),
                    }
                }
            }
        }
    }
    Ok(())
}

fn latest(shared: &Shared) -> Result<Telemetry, Ended> {
    shared.latest().ok_or_else(|| (ProgramState::Failed, "the control thread stopped reporting".into()))
}

fn stopped(line: usize) -> Ended {
    (ProgramState::Stopped, format!("stopped at line {line} by a stop, disable or e-stop"))
}

fn ended_by(state: ArmState, line: usize) -> Ended {
    let how =
        if matches!(state, ArmState::Fault | ArmState::EStop) { ProgramState::Failed } else { ProgramState::Stopped };
    (how, format!("ended at line {line}: the arm is {state}"))
}

// On the embedded arm's example configuration, which a daemon without the simulator refuses.
#[cfg(all(test, feature = "sim"))]
mod tests {
    use super::*;
    use crate::config::Config;

    fn validator() -> Validator {
        let text = include_str!("../../examples/scarad-sim.toml");
        Validator::new(&Config::parse(text, std::path::Path::new("scarad-sim.toml")).unwrap())
    }

    /// The joints with the tip at `xy` (m), elbow up as the examples are.
    fn at(xy: [f64; 2]) -> JointVector<2> {
        validator().kinematics().inverse(&Cartesian::from(xy), Elbow::Up).unwrap()
    }

    fn run(text: &str) -> RunParams {
        RunParams {
            name: "test.ngc".into(),
            program: text.into(),
            rapid_speed_m_s: None,
            accel_m_s2: None,
            check_only: false,
        }
    }

    fn planned(text: &str, from_m: [f64; 2]) -> Result<PlannedProgram, String> {
        plan(&validator(), &run(text), &at(from_m), Mode::Lookahead)
    }

    fn paths(program: &PlannedProgram) -> Vec<Path> {
        let motion = |s: &Planned| match s {
            Planned::Motion { motion, .. } => Some(motion.route.path),
            Planned::Dwell { .. } => None,
        };
        program.steps.iter().filter_map(motion).collect()
    }

    #[test]
    fn the_rounded_square_is_one_blended_motion_within_its_tolerance_of_the_corners() {
        let text = include_str!("../../examples/rounded-square.ngc");
        let program = planned(text, [0.35, -0.075]).unwrap();
        let paths = paths(&program);
        assert_eq!(paths.len(), 1, "{:?}", program.steps);
        let square = paths[0];
        // Four sides, three corners blended (the last corner is the end).
        assert_eq!(square.segments().len(), 7);
        for corner in [[0.5, -0.075], [0.5, 0.075], [0.35, 0.075]] {
            let cut = square.distance(&Cartesian::from(corner));
            assert!((cut - 0.2e-3).abs() < 1e-9, "corner {corner:?} is cut by {cut} m");
        }
        assert!((square.end() - Cartesian::new(0.35, -0.075)).norm() < 1e-12);
        assert_eq!(program.plan.motions, 1);
    }

    #[test]
    fn a_corner_next_to_an_arc_ends_a_motion_at_rest_and_a_dwell_is_a_step() {
        // A line, then a half circle that starts at right angles to it, a dwell, a rapid.
        let text = "G21 G90 G64 P0.1\nG1 X400 Y0 F3000\nG2 X500 Y0 R50\nG4 P0.5\nG0 X350 Y0\nM2";
        let program = planned(text, [0.35, 0.0]).unwrap();
        assert_eq!(program.steps.len(), 4, "{:?}", program.steps);
        let lines: Vec<usize> = program.steps.iter().map(Planned::line).collect();
        assert_eq!(lines, [2, 3, 4, 5]);
        assert!(matches!(program.steps[2], Planned::Dwell { duration_s, .. } if duration_s == 0.5));
        assert_eq!((program.plan.motions, program.plan.dwell_s), (3, 0.5));
        let expected = 0.05 + 0.05 * std::f64::consts::PI + 0.15;
        assert!((program.plan.length_m - expected).abs() < 1e-9, "{}", program.plan.length_m);
    }

    #[test]
    fn errors_name_the_line() {
        let square = include_str!("../../examples/rounded-square.ngc");
        // A syntax error on line 7, and the parser's column.
        let mut lines: Vec<&str> = square.lines().collect();
        lines[6] = "G1 X500 Y-75 F6000 Q1";
        let e = planned(&lines.join("\n"), [0.35, -0.075]).unwrap_err();
        assert!(e.starts_with("test.ngc: line 7, column"), "{e}");
        // Out of reach, on line 9 of the square: named by its line and where.
        lines[6] = "G1 X500 Y-75 F6000";
        lines[8] = "G1 X950 Y75";
        let e = planned(&lines.join("\n"), [0.35, -0.075]).unwrap_err();
        assert!(e.starts_with("test.ngc: line 9: at ("), "{e}");
        assert!(e.contains("of a singularity"), "{e}");
        // Through the singularity margin around the base, by a rapid on line 2.
        let e = planned("G21 G90\nG0 X10 Y0\nM2", [0.35, 0.0]).unwrap_err();
        assert!(e.starts_with("test.ngc: line 2: at ("), "{e}");
        // A feed over the tip's speed limit (2.5 m/s = 150000 mm/min), on line 3.
        let e = planned("G21 G90\nG64 P0.1\nG1 X400 F200000\nM2", [0.35, 0.0]).unwrap_err();
        assert!(e.starts_with("test.ngc: line 3: the feed F200000 is 3.333 m/s"), "{e}");
    }

    #[test]
    fn bad_names_limits_and_too_many_steps_are_refused() {
        let mut params = run("G1 X400 F3000");
        params.name = "a\nb".into();
        let refuse = |p: &RunParams| plan(&validator(), p, &at([0.35, 0.0]), Mode::Lookahead).unwrap_err();
        assert!(refuse(&params).contains("printable"));
        params.name = "ok.ngc".into();
        params.rapid_speed_m_s = Some(3.0);
        assert!(refuse(&params).starts_with("rapid_speed_m_s 3 must be positive and at most the tip's limit 2.5"));
        params.rapid_speed_m_s = None;
        params.accel_m_s2 = Some(f64::NAN);
        assert!(refuse(&params).starts_with("accel_m_s2 NaN"));
        // Dwells alone, one step each: one more than a program may have.
        let dwells = "G4 P0.001\n".repeat(MAX_PROGRAM_STEPS + 1);
        let e = planned(&dwells, [0.35, 0.0]).unwrap_err();
        assert!(
            e.contains(&format!("line {}: the program has more than {MAX_PROGRAM_STEPS} steps", MAX_PROGRAM_STEPS + 1)),
            "{e}"
        );
        assert_eq!(planned(&dwells[..10 * MAX_PROGRAM_STEPS], [0.35, 0.0]).unwrap().steps.len(), MAX_PROGRAM_STEPS);
    }
}
