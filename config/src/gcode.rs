//! G-code programs: the LinuxCNC / RS-274 subset a 2-D arm needs, read into the moves the
//! path planner follows. Pure: the caller reads the file.
//!
//! Supported, with LinuxCNC's meaning: `G0` `G1` `G2` `G3` (arcs by `I J` or `R`, in the XY
//! plane), `G4 P` (dwell, s), `G17`, `G21`, `G61`/`G61.1` (exact stop), `G64 [P]` (blending),
//! `G90`/`G91`, `G91.1` (the only arc-centre mode: `I J` are offsets from the start), `G94`,
//! `F` (mm/min), `M2`/`M30`, `N` line numbers, `( )` and `;` comments and `%` delimiter lines.
//! Whitespace is ignored outside comments, as in LinuxCNC, so `G 1 X 1 0` is `G1 X10`.
//!
//! Choices where LinuxCNC leaves it to the machine or has no equivalent:
//! - The first move starts at the tip's position, given to [`Program::parse`]; it is also
//!   the position of an axis a move leaves out, and the origin of `G91` moves.
//! - `G64` without `P` (or with `P0`, which LinuxCNC treats alike: "no tolerance") blends
//!   with [`DEFAULT_BLEND_TOLERANCE_MM`]: the planner needs a tolerance. `G64` is in effect
//!   at the start, as in LinuxCNC.
//! - Consecutive feed moves with the same speed and blend tolerance make one [`Motion`]; a
//!   change of `F` or of the `G64` tolerance, a `G0`, a `G4` or `G61` ends it, and the arm
//!   stops between motions.
//! - A program without `M2`/`M30` ends at its last line (LinuxCNC would ask for one). A
//!   program that opens with `%` must close with `%` or `M2`/`M30`, as in LinuxCNC.
//! - Moves to where the tip already is (within 1 nm) are dropped, so every piece has a
//!   length; an `I J` arc ending there is a full circle.
//! - Numbers are limited to ±[`MAX_NUMBER`]: nothing an arm of a metre needs is larger, and
//!   it keeps every length, and so [`Program::sample`], finite.

use scarad_control::{Cartesian, Segment};
use std::f64::consts::TAU;

/// Blend tolerance of `G64` without `P`, or with `P0` (mm).
pub const DEFAULT_BLEND_TOLERANCE_MM: f64 = 0.1;

/// Largest magnitude of any number in a program (mm, mm/min, s).
pub const MAX_NUMBER: f64 = 1e6;

/// How much the end point's distance from an `I J` arc's centre may differ from the
/// start's (mm). LinuxCNC's rule (`arc_data_ijk`) is: refused when the difference exceeds
/// 100 T, or exceeds both T and 0.1 % of the radius. LinuxCNC's default T is 0.028 mm; we
/// take the stricter 0.002 mm, which still accepts ends rounded to 4 decimals.
pub const ARC_RADIUS_TOLERANCE_MM: f64 = 0.002;

/// The relative part of the `I J` arc check: 0.1 % of the radius, as LinuxCNC.
const ARC_RELATIVE_TOLERANCE: f64 = 0.001;

/// LinuxCNC's `RADIUS_TOLERANCE_MM` (0.00005 in): arcs of a smaller radius are refused, and
/// an `R` arc may be short of reaching its end by this much (mm).
const ZERO_RADIUS_MM: f64 = 0.00127;

/// Points closer than this are the same point (mm): the tip's position, converted from
/// metres, is off the programmed numbers by rounding.
const SAME_POINT_MM: f64 = 1e-6;

/// Most points [`Piece::points`] returns, whatever the step: a bound on memory.
const MAX_POINTS_PER_PIECE: usize = 1 << 20;

const M_PER_MM: f64 = 1e-3;
const MM_MIN_PER_M_S: f64 = 60_000.0;

/// Why a program was refused: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}, column {column}: {problem}")]
pub struct GcodeError {
    /// The line, from 1.
    pub line: usize,
    /// The column of the offending word's letter (or character), from 1, in characters.
    pub column: usize,
    /// What is wrong.
    pub problem: GcodeProblem,
}

impl GcodeError {
    fn new(line: usize, column: usize, problem: GcodeProblem) -> GcodeError {
        GcodeError { line, column, problem }
    }
}

/// What is wrong with a line of a program.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GcodeProblem {
    /// A `(` without its `)` on the line.
    #[error("unclosed comment: `(` without `)`")]
    UnclosedComment,
    /// A `(` inside a comment.
    #[error("nested comment: a comment cannot contain `(`")]
    NestedComment,
    /// A character where a word's letter should be.
    #[error("unexpected character `{0}`: a word is a letter and a number")]
    UnexpectedCharacter(char),
    /// A letter without its number.
    #[error("{0} needs a number")]
    MissingNumber(char),
    /// A number that does not parse.
    #[error("{letter}{text}: `{text}` is not a number")]
    BadNumber {
        /// The word's letter.
        letter: char,
        /// The number's text.
        text: String,
    },
    /// A number beyond ±[`MAX_NUMBER`].
    #[error("{letter}{text}: numbers are limited to ±{max}", max = MAX_NUMBER)]
    NumberTooLarge {
        /// The word's letter.
        letter: char,
        /// The number's text.
        text: String,
    },
    /// A letter that is no word of the subset.
    #[error("unknown word {0}")]
    UnknownLetter(char),
    /// A G or M code that is not in the subset.
    #[error("{letter}{number} is not a supported code")]
    UnknownCode {
        /// `G` or `M`.
        letter: char,
        /// The code's number.
        number: f64,
    },
    /// A word RS-274 knows but the arm cannot do.
    #[error("{what} is not supported: {why}")]
    Unsupported {
        /// The word or feature.
        what: String,
        /// Why, or what to use instead.
        why: &'static str,
    },
    /// `N` after another word.
    #[error("the line number N must be the first word of the line")]
    LineNumberNotFirst,
    /// The same letter twice on one line.
    #[error("{0} appears twice on the line")]
    RepeatedWord(char),
    /// Two codes of one modal group on one line.
    #[error("{first} and {second} are both {group} codes: give one per line")]
    ModalConflict {
        /// The first code.
        first: String,
        /// The second code.
        second: String,
        /// The group's name.
        group: &'static str,
    },
    /// X or Y without G0–G3 on the line or in effect.
    #[error("{0} without a motion: give G0, G1, G2 or G3")]
    AxisWithoutMotion(char),
    /// I, J or R without an arc to use it.
    #[error("{0} is used only by G2 and G3")]
    ArcWordWithoutArc(char),
    /// P without G4 or G64.
    #[error("P is used only by G4 (dwell, s) and G64 (blend tolerance, mm)")]
    PWithoutUse,
    /// A feed move before any F.
    #[error("no feed rate: give F before the first G1/G2/G3")]
    NoFeed,
    /// F ≤ 0.
    #[error("F must be > 0 (mm/min), got {0}")]
    FeedNotPositive(f64),
    /// G4 without P.
    #[error("G4 needs P (the dwell, s)")]
    DwellWithoutP,
    /// G4 P < 0.
    #[error("G4 P must be ≥ 0 s, got {0}")]
    NegativeDwell(f64),
    /// G64 P < 0.
    #[error("G64 P must be ≥ 0 mm, got {0}")]
    NegativeBlendTolerance(f64),
    /// G2/G3 without X or Y.
    #[error("{0} needs X and/or Y (the end point)")]
    ArcWithoutEnd(&'static str),
    /// G2/G3 without I, J or R.
    #[error("{0} needs I and J or R")]
    ArcWithoutCentre(&'static str),
    /// Both I/J and R on one arc.
    #[error("an arc takes I and J or R, not both")]
    ArcBothForms,
    /// An arc's centre is at its start or end point.
    #[error("zero-radius arc: the centre is at the start or the end point")]
    ZeroRadiusArc,
    /// The end point is not on the start's circle.
    #[error(
        "the end point is {end_mm:.4} mm from the arc's centre, the start {start_mm:.4} mm: \
         they must agree within {tolerance} mm or 0.1 %",
        tolerance = ARC_RADIUS_TOLERANCE_MM
    )]
    ArcRadiusMismatch {
        /// The start point's distance from the centre (mm).
        start_mm: f64,
        /// The end point's distance from the centre (mm).
        end_mm: f64,
    },
    /// `R` is too small for the distance between the start and end points.
    #[error("R{radius_mm} is too small: the end point is {chord_mm:.4} mm from the start, more than 2|R|")]
    ArcRadiusTooSmall {
        /// The radius given (mm, signed).
        radius_mm: f64,
        /// The distance from the start to the end point (mm).
        chord_mm: f64,
    },
    /// An `R` arc ending where it starts.
    #[error("an R arc cannot end where it starts: give a full circle by I and J")]
    ClosedRadiusArc,
    /// A `%` line neither first nor closing a program opened by `%`.
    #[error("`%` may only open the program, or close one that `%` opened")]
    MisplacedPercent,
    /// A program opened by `%` that neither closes with `%` nor ends with M2/M30.
    #[error("the program opened with `%` but has no closing `%` (or M2/M30)")]
    NoClosingPercent,
}

/// A program: what the arm does, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    /// The steps, in order; each ends at rest.
    pub steps: Vec<ProgramStep>,
}

/// One thing the arm does, ending at rest.
#[derive(Debug, Clone, PartialEq)]
pub enum ProgramStep {
    /// `G0`: straight to `to_m` at the caller's rapid speed.
    Rapid {
        /// Where it starts (m).
        from_m: [f64; 2],
        /// Where it ends (m).
        to_m: [f64; 2],
        /// Its source line.
        line: usize,
    },
    /// A run of feed moves followed without stopping.
    Move(Motion),
    /// `G4`: standing still.
    Dwell {
        /// How long (s).
        duration_s: f64,
        /// Its source line.
        line: usize,
    },
}

/// Consecutive feed moves (`G1`/`G2`/`G3`) that the arm follows without stopping, at one
/// speed: under `G61` a single piece.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// Where the first piece starts (m).
    pub start_m: [f64; 2],
    /// The pieces, each starting where the one before ends; never empty.
    pub pieces: Vec<Piece>,
    /// The feed speed (m/s).
    pub speed_m_s: f64,
    /// How far the corners between pieces may be cut (m, `G64 P`); `None` under `G61`.
    pub blend_tolerance_m: Option<f64>,
}

/// One feed move; it starts where the one before it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Piece {
    /// `G1`: a straight line.
    Line {
        /// Its end point (m).
        to_m: [f64; 2],
        /// Its source line.
        line: usize,
    },
    /// `G2`/`G3`: a circular arc about `center_m`.
    Arc {
        /// Its end point (m), as programmed: within [`ARC_RADIUS_TOLERANCE_MM`] or 0.1 % of
        /// the start's circle.
        to_m: [f64; 2],
        /// Its centre (m).
        center_m: [f64; 2],
        /// Angle swept about the centre, positive counter-clockwise (`G3`), negative
        /// clockwise (`G2`), at most one turn in magnitude (rad).
        sweep_rad: f64,
        /// Its source line.
        line: usize,
    },
}

impl Program {
    /// Reads `text`, whose first move starts at the tip's position `start_m` (m).
    ///
    /// ```
    /// use scarad_config::{Program, ProgramStep};
    /// let program = Program::parse("G21 G90 G17\nG1 X400 Y0 F6000\nM2", [0.3, 0.0]).unwrap();
    /// let ProgramStep::Move(motion) = &program.steps[0] else { panic!() };
    /// assert_eq!((motion.pieces[0].to_m(), motion.speed_m_s), ([0.4, 0.0], 0.1));
    /// let error = Program::parse("G1 X400 Z1 F6000", [0.3, 0.0]).unwrap_err();
    /// assert_eq!(error.to_string(), "line 1, column 9: Z is not supported: the arm moves in the XY plane");
    /// ```
    pub fn parse(text: &str, start_m: [f64; 2]) -> Result<Program, GcodeError> {
        let mut interpreter = Interpreter::new(start_m);
        let mut opened_by_percent = false;
        let mut seen_code = false;
        let mut lines = 0;
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            lines = line;
            let chars = significant(raw, line)?;
            match chars.as_slice() {
                [] => continue,
                [('%', column)] => {
                    if opened_by_percent {
                        return Ok(interpreter.finish());
                    }
                    if seen_code {
                        return Err(GcodeError::new(line, *column, GcodeProblem::MisplacedPercent));
                    }
                    opened_by_percent = true;
                    continue;
                }
                _ => seen_code = true,
            }
            let block = Block::read(&chars, line)?;
            if interpreter.execute(&block)? == Flow::End {
                return Ok(interpreter.finish());
            }
        }
        if opened_by_percent {
            return Err(GcodeError::new(lines, 1, GcodeProblem::NoClosingPercent));
        }
        Ok(interpreter.finish())
    }

    /// Points along every move, rapids included, at most `step_m` apart (m), each with its
    /// source line: for the caller to check reachability and limits and name the line. Each
    /// move's start point is included; a step that is not positive gives only the ends.
    pub fn sample(&self, step_m: f64) -> Vec<(usize, [f64; 2])> {
        let mut points = Vec::new();
        for step in &self.steps {
            match step {
                ProgramStep::Rapid { from_m, to_m, line } => {
                    let piece = Piece::Line { to_m: *to_m, line: *line };
                    points.push((*line, *from_m));
                    points.extend(piece.points(*from_m, step_m).into_iter().map(|p| (*line, p)));
                }
                ProgramStep::Move(motion) => points.extend(motion.sample(step_m)),
                ProgramStep::Dwell { .. } => {}
            }
        }
        points
    }
}

impl Motion {
    /// Where the last piece ends (m).
    pub fn end_m(&self) -> [f64; 2] {
        self.pieces.last().map_or(self.start_m, Piece::to_m)
    }

    /// The pieces as the path planner's segments, corners unblended. An arc's radius is its
    /// start's distance from the centre, so it ends within the arc check's tolerance of the
    /// programmed end.
    pub fn segments(&self) -> Vec<Segment> {
        self.with_starts().map(|(from, piece)| piece.segment(from)).collect()
    }

    /// As [`Program::sample`], for this motion alone.
    pub fn sample(&self, step_m: f64) -> Vec<(usize, [f64; 2])> {
        let first_line = self.pieces.first().map_or(0, Piece::line);
        let mut points = vec![(first_line, self.start_m)];
        for (from, piece) in self.with_starts() {
            points.extend(piece.points(from, step_m).into_iter().map(|p| (piece.line(), p)));
        }
        points
    }

    /// Each piece with its start point.
    fn with_starts(&self) -> impl Iterator<Item = ([f64; 2], &Piece)> {
        let starts = std::iter::once(self.start_m).chain(self.pieces.iter().map(Piece::to_m));
        starts.zip(&self.pieces)
    }
}

impl Piece {
    /// Its end point (m).
    pub fn to_m(&self) -> [f64; 2] {
        match *self {
            Piece::Line { to_m, .. } | Piece::Arc { to_m, .. } => to_m,
        }
    }

    /// Its source line.
    pub fn line(&self) -> usize {
        match *self {
            Piece::Line { line, .. } | Piece::Arc { line, .. } => line,
        }
    }

    /// Its length from `from_m` (m); an arc's by its start radius.
    pub fn length_m(&self, from_m: [f64; 2]) -> f64 {
        match *self {
            Piece::Line { to_m, .. } => distance(from_m, to_m),
            Piece::Arc { center_m, sweep_rad, .. } => distance(from_m, center_m) * sweep_rad.abs(),
        }
    }

    /// Points from `from_m` (excluded) to the end (included), at most `step_m` apart (m),
    /// evenly spaced; at most 2²⁰ of them, and only the end if `step_m` is not positive. An
    /// arc's radius changes evenly from the start's to the end's, as LinuxCNC moves.
    pub fn points(&self, from_m: [f64; 2], step_m: f64) -> Vec<[f64; 2]> {
        let length = self.length_m(from_m);
        let count = if step_m > 0.0 { ((length / step_m).ceil() as usize).clamp(1, MAX_POINTS_PER_PIECE) } else { 1 };
        (1..=count).map(|k| self.at(from_m, k as f64 / count as f64)).collect()
    }

    /// The point a `fraction` of the way along from `from_m`.
    fn at(&self, from_m: [f64; 2], fraction: f64) -> [f64; 2] {
        match *self {
            Piece::Line { to_m, .. } => [0, 1].map(|k| from_m[k] + (to_m[k] - from_m[k]) * fraction),
            Piece::Arc { to_m, center_m, sweep_rad, .. } => {
                let (start_radius, end_radius) = (distance(from_m, center_m), distance(to_m, center_m));
                let radius = start_radius + (end_radius - start_radius) * fraction;
                let angle = angle_about(center_m, from_m) + sweep_rad * fraction;
                [center_m[0] + radius * angle.cos(), center_m[1] + radius * angle.sin()]
            }
        }
    }

    /// The path planner's segment from `from_m`.
    fn segment(&self, from_m: [f64; 2]) -> Segment {
        let start = Cartesian::from(from_m);
        match *self {
            Piece::Line { to_m, .. } => {
                let offset = Cartesian::from(to_m) - start;
                Segment::Line { start, direction: offset.normalize(), length_m: offset.norm() }
            }
            Piece::Arc { center_m, sweep_rad, .. } => Segment::Arc {
                center: Cartesian::from(center_m),
                radius_m: distance(from_m, center_m),
                start_angle_rad: angle_about(center_m, from_m),
                sweep_rad,
            },
        }
    }
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

/// The angle of `p` about `center` (rad).
fn angle_about(center: [f64; 2], p: [f64; 2]) -> f64 {
    (p[1] - center[1]).atan2(p[0] - center[0])
}

fn mm_to_m(p: [f64; 2]) -> [f64; 2] {
    p.map(|v| v * M_PER_MM)
}

/// The line's characters that matter, each with its column: comments and whitespace
/// removed, as LinuxCNC reads a line.
fn significant(raw: &str, line: usize) -> Result<Vec<(char, usize)>, GcodeError> {
    let mut kept = Vec::new();
    let mut chars = raw.chars().zip(1..);
    while let Some((c, column)) = chars.next() {
        match c {
            ';' => break,
            '(' => skip_comment(&mut chars, line, column)?,
            c if c.is_whitespace() => {}
            c => kept.push((c, column)),
        }
    }
    Ok(kept)
}

/// Consumes a comment up to its `)`; `open_column` is where its `(` is.
fn skip_comment(
    chars: &mut impl Iterator<Item = (char, usize)>,
    line: usize,
    open_column: usize,
) -> Result<(), GcodeError> {
    for (c, column) in chars {
        match c {
            ')' => return Ok(()),
            '(' => return Err(GcodeError::new(line, column, GcodeProblem::NestedComment)),
            _ => {}
        }
    }
    Err(GcodeError::new(line, open_column, GcodeProblem::UnclosedComment))
}

/// A letter and its number, and the column of the letter.
#[derive(Debug, Clone, Copy)]
struct Word {
    letter: char,
    number: f64,
    column: usize,
}

impl Word {
    fn error(&self, line: usize, problem: GcodeProblem) -> GcodeError {
        GcodeError::new(line, self.column, problem)
    }
}

/// The words of a line, from its significant characters.
fn words(chars: &[(char, usize)], line: usize) -> Result<Vec<Word>, GcodeError> {
    if let Some(&('/', column)) = chars.first() {
        let problem = GcodeProblem::Unsupported { what: "block delete `/`".into(), why: "remove the line or the `/`" };
        return Err(GcodeError::new(line, column, problem));
    }
    let mut words = Vec::new();
    let mut rest = chars;
    while let Some((&(c, column), after)) = rest.split_first() {
        if !c.is_ascii_alphabetic() {
            return Err(GcodeError::new(line, column, GcodeProblem::UnexpectedCharacter(c)));
        }
        let letter = c.to_ascii_uppercase();
        let length = after.iter().take_while(|&&(c, _)| matches!(c, '0'..='9' | '.' | '+' | '-')).count();
        let text: String = after[..length].iter().map(|(c, _)| c).collect();
        let number = number(letter, text).map_err(|problem| GcodeError::new(line, column, problem))?;
        words.push(Word { letter, number, column });
        rest = &after[length..];
    }
    Ok(words)
}

/// The number of a word: sign, digits and at most one point, as RS-274.
fn number(letter: char, text: String) -> Result<f64, GcodeProblem> {
    if text.is_empty() {
        return Err(GcodeProblem::MissingNumber(letter));
    }
    // The text has only digits, signs and points, so Rust's grammar is RS-274's here.
    let Ok(number) = text.parse::<f64>() else {
        return Err(GcodeProblem::BadNumber { letter, text });
    };
    if number.abs() > MAX_NUMBER {
        return Err(GcodeProblem::NumberTooLarge { letter, text });
    }
    Ok(number)
}

/// The modal groups of the supported codes (LinuxCNC's groups; at most one code of each
/// on a line).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Group {
    Motion,
    NonModal,
    Plane,
    ArcDistance,
    Distance,
    FeedMode,
    Units,
    PathControl,
    Stop,
}

impl Group {
    fn name(self) -> &'static str {
        match self {
            Group::Motion => "motion",
            Group::NonModal => "non-modal",
            Group::Plane => "plane",
            Group::ArcDistance => "arc-centre mode",
            Group::Distance => "distance mode",
            Group::FeedMode => "feed mode",
            Group::Units => "units",
            Group::PathControl => "path control",
            Group::Stop => "program end",
        }
    }
}

/// A supported G or M code.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Code {
    Rapid,
    Linear,
    Clockwise,
    CounterClockwise,
    Dwell,
    PlaneXy,
    IncrementalCentre,
    Absolute,
    Incremental,
    FeedPerMinute,
    Millimetres,
    ExactStop,
    Blend,
    End,
}

impl Code {
    /// The code of word `G…` or `M…`, or why it is refused.
    fn of(word: &Word) -> Result<Code, GcodeProblem> {
        // Codes are numbered in tenths (G61.1); a number between tenths is no code.
        let tenths = word.number * 10.0;
        let known = ((tenths.round() - tenths).abs() < 1e-9).then_some(tenths.round() as i64);
        let name = format!("{}{}", word.letter, word.number);
        let unsupported = |what: String, why| Err(GcodeProblem::Unsupported { what, why });
        match (word.letter, known) {
            ('G', Some(0)) => Ok(Code::Rapid),
            ('G', Some(10)) => Ok(Code::Linear),
            ('G', Some(20)) => Ok(Code::Clockwise),
            ('G', Some(30)) => Ok(Code::CounterClockwise),
            ('G', Some(40)) => Ok(Code::Dwell),
            ('G', Some(170)) => Ok(Code::PlaneXy),
            ('G', Some(180 | 190)) => unsupported(name, "the arm moves in the XY plane (G17)"),
            ('G', Some(200)) => unsupported("G20 (inches)".into(), "use G21 (millimetres)"),
            ('G', Some(210)) => Ok(Code::Millimetres),
            ('G', Some(610 | 611)) => Ok(Code::ExactStop),
            ('G', Some(640)) => Ok(Code::Blend),
            ('G', Some(900)) => Ok(Code::Absolute),
            ('G', Some(901)) => unsupported(name, "I and J are offsets from the arc's start (G91.1)"),
            ('G', Some(910)) => Ok(Code::Incremental),
            ('G', Some(911)) => Ok(Code::IncrementalCentre),
            ('G', Some(930 | 950)) => unsupported(name, "F is in mm/min (G94)"),
            ('G', Some(940)) => Ok(Code::FeedPerMinute),
            ('M', Some(0 | 10 | 600)) => unsupported(name, "the program cannot pause"),
            ('M', Some(20 | 300)) => Ok(Code::End),
            (letter, _) => Err(GcodeProblem::UnknownCode { letter, number: word.number }),
        }
    }

    fn group(self) -> Group {
        match self {
            Code::Rapid | Code::Linear | Code::Clockwise | Code::CounterClockwise => Group::Motion,
            Code::Dwell => Group::NonModal,
            Code::PlaneXy => Group::Plane,
            Code::IncrementalCentre => Group::ArcDistance,
            Code::Absolute | Code::Incremental => Group::Distance,
            Code::FeedPerMinute => Group::FeedMode,
            Code::Millimetres => Group::Units,
            Code::ExactStop | Code::Blend => Group::PathControl,
            Code::End => Group::Stop,
        }
    }
}

/// A number word's value and its column.
#[derive(Debug, Clone, Copy)]
struct Value {
    number: f64,
    column: usize,
}

/// One line's words, checked for repeats and modal conflicts.
#[derive(Debug, Default)]
struct Block {
    line: usize,
    codes: Vec<(Code, Word)>,
    x: Option<Value>,
    y: Option<Value>,
    i: Option<Value>,
    j: Option<Value>,
    r: Option<Value>,
    f: Option<Value>,
    p: Option<Value>,
}

impl Block {
    fn read(chars: &[(char, usize)], line: usize) -> Result<Block, GcodeError> {
        let mut block = Block { line, ..Block::default() };
        for (index, word) in words(chars, line)?.into_iter().enumerate() {
            match word.letter {
                'G' | 'M' => block.add_code(word)?,
                'N' if index == 0 => {}
                'N' => return Err(word.error(line, GcodeProblem::LineNumberNotFirst)),
                letter => {
                    let slot = block.slot(letter).map_err(|problem| word.error(line, problem))?;
                    if slot.is_some() {
                        return Err(word.error(line, GcodeProblem::RepeatedWord(letter)));
                    }
                    *slot = Some(Value { number: word.number, column: word.column });
                }
            }
        }
        Ok(block)
    }

    fn add_code(&mut self, word: Word) -> Result<(), GcodeError> {
        let code = Code::of(&word).map_err(|problem| word.error(self.line, problem))?;
        if let Some((other, first)) = self.codes.iter().find(|(other, _)| other.group() == code.group()) {
            let name = |w: &Word| format!("{}{}", w.letter, w.number);
            let problem =
                GcodeProblem::ModalConflict { first: name(first), second: name(&word), group: other.group().name() };
            return Err(word.error(self.line, problem));
        }
        self.codes.push((code, word));
        Ok(())
    }

    /// Where the value of `letter` goes, or why there is no such word.
    fn slot(&mut self, letter: char) -> Result<&mut Option<Value>, GcodeProblem> {
        let unsupported = |why| Err(GcodeProblem::Unsupported { what: letter.to_string(), why });
        match letter {
            'X' => Ok(&mut self.x),
            'Y' => Ok(&mut self.y),
            'I' => Ok(&mut self.i),
            'J' => Ok(&mut self.j),
            'R' => Ok(&mut self.r),
            'F' => Ok(&mut self.f),
            'P' => Ok(&mut self.p),
            'Z' => unsupported("the arm moves in the XY plane"),
            'A' | 'B' | 'C' | 'U' | 'V' | 'W' => unsupported("the arm has only the X and Y axes"),
            'K' => unsupported("arcs are in the XY plane: give I and J"),
            _ => Err(GcodeProblem::UnknownLetter(letter)),
        }
    }

    /// The line's code of `group`, with its column.
    fn code(&self, group: Group) -> Option<(Code, usize)> {
        self.codes.iter().find(|(code, _)| code.group() == group).map(|(code, word)| (*code, word.column))
    }

    fn has(&self, code: Code) -> bool {
        self.codes.iter().any(|(c, _)| *c == code)
    }

    fn error(&self, column: usize, problem: GcodeProblem) -> GcodeError {
        GcodeError::new(self.line, column, problem)
    }
}

/// Whether the program goes on after a line.
#[derive(Debug, PartialEq)]
enum Flow {
    Continue,
    End,
}

/// The modal state while a program is read, and what it has made so far.
struct Interpreter {
    position_mm: [f64; 2],
    /// The motion code in effect (G0–G3), none before the first.
    motion: Option<Code>,
    incremental: bool,
    feed_mm_min: Option<f64>,
    /// The `G64` tolerance (mm); `None` under `G61`.
    blend_mm: Option<f64>,
    steps: Vec<ProgramStep>,
    /// The motion being extended by consecutive feed moves.
    run: Option<Motion>,
}

impl Interpreter {
    fn new(start_m: [f64; 2]) -> Interpreter {
        Interpreter {
            position_mm: start_m.map(|v| v / M_PER_MM),
            motion: None,
            incremental: false,
            feed_mm_min: None,
            blend_mm: Some(DEFAULT_BLEND_TOLERANCE_MM),
            steps: Vec::new(),
            run: None,
        }
    }

    fn finish(mut self) -> Program {
        self.end_run();
        Program { steps: self.steps }
    }

    /// Carries out a line in LinuxCNC's order: feed, dwell, modes, motion, end.
    fn execute(&mut self, block: &Block) -> Result<Flow, GcodeError> {
        self.set_feed(block)?;
        self.check_p_used(block)?;
        self.dwell(block)?;
        self.set_path_control(block)?;
        match block.code(Group::Distance) {
            Some((Code::Incremental, _)) => self.incremental = true,
            Some(_) => self.incremental = false,
            None => {}
        }
        self.move_to(block)?;
        Ok(if block.code(Group::Stop).is_some() { Flow::End } else { Flow::Continue })
    }

    fn set_feed(&mut self, block: &Block) -> Result<(), GcodeError> {
        if let Some(f) = block.f {
            if f.number <= 0.0 {
                return Err(block.error(f.column, GcodeProblem::FeedNotPositive(f.number)));
            }
            self.feed_mm_min = Some(f.number);
        }
        Ok(())
    }

    fn check_p_used(&self, block: &Block) -> Result<(), GcodeError> {
        match block.p {
            Some(p) if !block.has(Code::Dwell) && !block.has(Code::Blend) => {
                Err(block.error(p.column, GcodeProblem::PWithoutUse))
            }
            _ => Ok(()),
        }
    }

    fn dwell(&mut self, block: &Block) -> Result<(), GcodeError> {
        let Some((_, column)) = block.code(Group::NonModal) else { return Ok(()) };
        let p = block.p.ok_or_else(|| block.error(column, GcodeProblem::DwellWithoutP))?;
        if p.number < 0.0 {
            return Err(block.error(p.column, GcodeProblem::NegativeDwell(p.number)));
        }
        self.end_run();
        self.steps.push(ProgramStep::Dwell { duration_s: p.number, line: block.line });
        Ok(())
    }

    fn set_path_control(&mut self, block: &Block) -> Result<(), GcodeError> {
        match block.code(Group::PathControl) {
            Some((Code::ExactStop, _)) => self.blend_mm = None,
            Some(_) => self.blend_mm = Some(blend_tolerance_mm(block)?),
            None => {}
        }
        Ok(())
    }

    /// The line's move, if any: by its motion code, or by the one in effect when it gives
    /// X or Y (LinuxCNC's "motion to be").
    fn move_to(&mut self, block: &Block) -> Result<(), GcodeError> {
        let explicit = block.code(Group::Motion);
        if let Some((code, _)) = explicit {
            self.motion = Some(code);
        }
        let axis = block.x.map(|v| ('X', v)).or(block.y.map(|v| ('Y', v)));
        let motion = if explicit.is_some() || axis.is_some() { self.motion } else { None };
        if !matches!(motion, Some(Code::Clockwise | Code::CounterClockwise)) {
            check_unused_arc_words(block)?;
        }
        let column = explicit.map_or_else(|| axis.map_or(0, |(_, v)| v.column), |(_, column)| column);
        match (motion, axis) {
            (None, Some((letter, v))) => Err(block.error(v.column, GcodeProblem::AxisWithoutMotion(letter))),
            // G0 or G1 alone sets the mode, as LinuxCNC; an arc needs its end.
            (None, None) | (Some(Code::Rapid | Code::Linear), None) => Ok(()),
            (Some(code), None) => Err(block.error(column, GcodeProblem::ArcWithoutEnd(arc_name(code)))),
            (Some(code), Some(_)) => {
                let target = self.target(block);
                match code {
                    Code::Rapid => self.rapid(target, block.line),
                    Code::Linear => self.line(target, block, column)?,
                    _ => self.arc(target, code, block, column)?,
                }
                self.position_mm = target;
                Ok(())
            }
        }
    }

    /// Where X and Y take the tip: absolute or incremental, an axis left out staying put.
    fn target(&self, block: &Block) -> [f64; 2] {
        let axes = [block.x, block.y];
        [0, 1].map(|k| match axes[k] {
            Some(v) if self.incremental => self.position_mm[k] + v.number,
            Some(v) => v.number,
            None => self.position_mm[k],
        })
    }

    fn rapid(&mut self, target_mm: [f64; 2], line: usize) {
        if distance(target_mm, self.position_mm) <= SAME_POINT_MM {
            return;
        }
        self.end_run();
        self.steps.push(ProgramStep::Rapid { from_m: mm_to_m(self.position_mm), to_m: mm_to_m(target_mm), line });
    }

    fn line(&mut self, target_mm: [f64; 2], block: &Block, column: usize) -> Result<(), GcodeError> {
        let speed_m_s = self.speed_m_s(block, column)?;
        if distance(target_mm, self.position_mm) > SAME_POINT_MM {
            self.feed(Piece::Line { to_m: mm_to_m(target_mm), line: block.line }, speed_m_s);
        }
        Ok(())
    }

    fn arc(&mut self, target_mm: [f64; 2], code: Code, block: &Block, column: usize) -> Result<(), GcodeError> {
        let speed_m_s = self.speed_m_s(block, column)?;
        let clockwise = code == Code::Clockwise;
        let start = self.position_mm;
        let (center, sweep_rad) = match (block.r, block.i.or(block.j)) {
            (Some(r), Some(_)) => return Err(block.error(r.column, GcodeProblem::ArcBothForms)),
            (Some(r), None) => {
                radius_form(start, target_mm, r.number, clockwise).map_err(|p| block.error(r.column, p))?
            }
            (None, Some(ij)) => {
                let offset = [block.i, block.j].map(|v| v.map_or(0.0, |v| v.number));
                centre_form(start, target_mm, offset, clockwise).map_err(|p| block.error(ij.column, p))?
            }
            (None, None) => return Err(block.error(column, GcodeProblem::ArcWithoutCentre(arc_name(code)))),
        };
        let piece = Piece::Arc { to_m: mm_to_m(target_mm), center_m: mm_to_m(center), sweep_rad, line: block.line };
        self.feed(piece, speed_m_s);
        Ok(())
    }

    /// The feed speed of a feed move whose motion word is at `column` (m/s).
    fn speed_m_s(&self, block: &Block, column: usize) -> Result<f64, GcodeError> {
        let feed = self.feed_mm_min.ok_or_else(|| block.error(column, GcodeProblem::NoFeed))?;
        Ok(feed / MM_MIN_PER_M_S)
    }

    /// Adds a feed move: to the run if it goes on at the same speed and tolerance, else as
    /// the start of a new one. Under G61 every piece is its own motion.
    fn feed(&mut self, piece: Piece, speed_m_s: f64) {
        let blend_tolerance_m = self.blend_mm.map(|t| t * M_PER_MM);
        if let Some(run) = &mut self.run {
            if blend_tolerance_m.is_some() && run.speed_m_s == speed_m_s && run.blend_tolerance_m == blend_tolerance_m {
                run.pieces.push(piece);
                return;
            }
        }
        self.end_run();
        let start_m = mm_to_m(self.position_mm);
        self.run = Some(Motion { start_m, pieces: vec![piece], speed_m_s, blend_tolerance_m });
    }

    fn end_run(&mut self) {
        if let Some(run) = self.run.take() {
            self.steps.push(ProgramStep::Move(run));
        }
    }
}

/// The tolerance of a `G64` line (mm).
fn blend_tolerance_mm(block: &Block) -> Result<f64, GcodeError> {
    match block.p {
        Some(p) if p.number < 0.0 => Err(block.error(p.column, GcodeProblem::NegativeBlendTolerance(p.number))),
        Some(p) if p.number > 0.0 => Ok(p.number),
        // LinuxCNC's G64 P0 is G64 alone: no tolerance asked for.
        _ => Ok(DEFAULT_BLEND_TOLERANCE_MM),
    }
}

fn arc_name(code: Code) -> &'static str {
    if code == Code::Clockwise {
        "G2"
    } else {
        "G3"
    }
}

/// I, J and R are errors on a line without an arc.
fn check_unused_arc_words(block: &Block) -> Result<(), GcodeError> {
    let words = [('I', block.i), ('J', block.j), ('R', block.r)];
    match words.iter().filter_map(|(letter, v)| v.map(|v| (*letter, v))).min_by_key(|(_, v)| v.column) {
        Some((letter, v)) => Err(block.error(v.column, GcodeProblem::ArcWordWithoutArc(letter))),
        None => Ok(()),
    }
}

/// The centre and sweep of an arc whose centre is `offset` from its start (mm), checked as
/// LinuxCNC's `arc_data_ijk` (see [`ARC_RADIUS_TOLERANCE_MM`]).
fn centre_form(
    start: [f64; 2],
    end: [f64; 2],
    offset: [f64; 2],
    clockwise: bool,
) -> Result<([f64; 2], f64), GcodeProblem> {
    let center = [start[0] + offset[0], start[1] + offset[1]];
    let (start_mm, end_mm) = (distance(start, center), distance(end, center));
    if start_mm < ZERO_RADIUS_MM || end_mm < ZERO_RADIUS_MM {
        return Err(GcodeProblem::ZeroRadiusArc);
    }
    let difference = (start_mm - end_mm).abs();
    let relative_ok = difference <= ARC_RELATIVE_TOLERANCE * start_mm.max(end_mm);
    if difference > 100.0 * ARC_RADIUS_TOLERANCE_MM || (difference > ARC_RADIUS_TOLERANCE_MM && !relative_ok) {
        return Err(GcodeProblem::ArcRadiusMismatch { start_mm, end_mm });
    }
    if distance(start, end) <= SAME_POINT_MM {
        return Ok((center, if clockwise { -TAU } else { TAU }));
    }
    Ok((center, sweep(center, start, end, clockwise)))
}

/// The centre and sweep of an arc of radius `radius` (mm; negative for the longer of the
/// two arcs), as LinuxCNC's `arc_data_r`.
fn radius_form(start: [f64; 2], end: [f64; 2], radius: f64, clockwise: bool) -> Result<([f64; 2], f64), GcodeProblem> {
    let chord = distance(start, end);
    if chord <= SAME_POINT_MM {
        return Err(GcodeProblem::ClosedRadiusArc);
    }
    let magnitude = radius.abs();
    if magnitude < ZERO_RADIUS_MM {
        return Err(GcodeProblem::ZeroRadiusArc);
    }
    if 0.5 * chord - magnitude > ZERO_RADIUS_MM {
        return Err(GcodeProblem::ArcRadiusTooSmall { radius_mm: radius, chord_mm: chord });
    }
    let half = (0.5 * chord).min(magnitude);
    // The centre is left of the chord (seen from the start) for a counter-clockwise shorter
    // arc or a clockwise longer one.
    let sign = if clockwise == (radius < 0.0) { 1.0 } else { -1.0 };
    let along = [(end[0] - start[0]) / chord, (end[1] - start[1]) / chord];
    let away = sign * (magnitude * magnitude - half * half).sqrt();
    let center = [0.5 * (start[0] + end[0]) - along[1] * away, 0.5 * (start[1] + end[1]) + along[0] * away];
    Ok((center, sweep(center, start, end, clockwise)))
}

/// The angle swept from `start` to `end` about `center` in the arc's direction (rad,
/// positive counter-clockwise); a full turn when they are at the same angle, as LinuxCNC.
fn sweep(center: [f64; 2], start: [f64; 2], end: [f64; 2], clockwise: bool) -> f64 {
    let counter_clockwise = angle_about(center, end) - angle_about(center, start);
    let forward = if clockwise { -counter_clockwise } else { counter_clockwise };
    let angle = forward.rem_euclid(TAU);
    let magnitude = if angle == 0.0 { TAU } else { angle };
    if clockwise {
        -magnitude
    } else {
        magnitude
    }
}
