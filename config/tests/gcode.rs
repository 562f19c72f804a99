//! The G-code reader: the words of the subset, the motions they make, every refusal with its
//! line and column, the example programs, and garbage that must be refused without a panic.

use scarad_config::{GcodeError, GcodeProblem, Motion, Piece, Program, ProgramStep};
use scarad_control::Segment;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Where the tip is when a test program starts (m).
const START_M: [f64; 2] = [0.4, 0.0];

const EXAMPLES: [(&str, &str); 3] = [
    ("rounded-square", include_str!("../../examples/rounded-square.ngc")),
    ("circle", include_str!("../../examples/circle.ngc")),
    ("paper-line", include_str!("../../examples/paper-line.ngc")),
];

fn parse(text: &str) -> Program {
    Program::parse(text, START_M).unwrap_or_else(|e| panic!("{text:?}: {e}"))
}

fn refusal(text: &str) -> GcodeError {
    match Program::parse(text, START_M) {
        Ok(program) => panic!("{text:?} was accepted: {program:?}"),
        Err(error) => error,
    }
}

fn motions(program: &Program) -> Vec<&Motion> {
    program
        .steps
        .iter()
        .filter_map(|step| match step {
            ProgramStep::Move(motion) => Some(motion),
            _ => None,
        })
        .collect()
}

/// The only motion of `text`.
fn motion(text: &str) -> Motion {
    let program = parse(text);
    match motions(&program).as_slice() {
        [motion] => (*motion).clone(),
        other => panic!("{text:?} made {} motions", other.len()),
    }
}

fn assert_near(a: [f64; 2], b: [f64; 2], tolerance: f64) {
    assert!((a[0] - b[0]).hypot(a[1] - b[1]) <= tolerance, "{a:?} is not within {tolerance} of {b:?}");
}

fn arc(piece: &Piece) -> ([f64; 2], f64) {
    match *piece {
        Piece::Arc { center_m, sweep_rad, .. } => (center_m, sweep_rad),
        Piece::Line { .. } => panic!("{piece:?} is not an arc"),
    }
}

#[test]
fn rounded_square_is_one_blended_motion_of_four_lines() {
    let program = parse(EXAMPLES[0].1);
    let [ProgramStep::Rapid { to_m, line: 5, .. }, ProgramStep::Move(square)] = program.steps.as_slice() else {
        panic!("{program:?}");
    };
    assert_near(*to_m, [0.35, -0.075], 1e-12);
    assert_eq!(square.start_m, *to_m);
    assert_eq!(square.speed_m_s, 0.1);
    assert_eq!(square.blend_tolerance_m, Some(2e-4));
    let corners: Vec<[f64; 2]> = square.pieces.iter().map(Piece::to_m).collect();
    let expected = [[0.5, -0.075], [0.5, 0.075], [0.35, 0.075], [0.35, -0.075]];
    for (corner, expected) in corners.iter().zip(expected) {
        assert_near(*corner, expected, 1e-12);
    }
    assert_eq!(square.pieces.iter().map(Piece::line).collect::<Vec<_>>(), [7, 8, 9, 10]);
    for segment in square.segments() {
        assert!(matches!(segment, Segment::Line { .. }) && (segment.length_m() - 0.15).abs() < 1e-12);
    }
}

#[test]
fn full_circle_by_i_j_sweeps_one_turn() {
    let circle = motion(EXAMPLES[1].1);
    let (center, sweep) = arc(&circle.pieces[0]);
    assert_near(center, [0.45, 0.05], 1e-12);
    assert_eq!(sweep, TAU);
    let clockwise = motion("G2 X400 Y0 I10 F600");
    assert_eq!(arc(&clockwise.pieces[0]).1, -TAU);
    let [Segment::Arc { radius_m, sweep_rad, .. }] = circle.segments()[..] else { panic!() };
    assert!((radius_m - 0.08).abs() < 1e-12 && sweep_rad == TAU);
}

#[test]
fn half_circle_numbers() {
    let start = [0.01, 0.0];
    for (code, sweep) in [("G3", PI), ("G2", -PI)] {
        let program = Program::parse(&format!("{code} X-10 Y0 I-10 J0 F600"), start).unwrap();
        let (center, swept) = arc(&motions(&program)[0].pieces[0]);
        assert_near(center, [0.0, 0.0], 1e-15);
        assert!((swept - sweep).abs() < 1e-12, "{code}: {swept}");
    }
}

#[test]
fn arc_by_radius_takes_the_shorter_or_the_longer_way() {
    // From (400, 0) to (410, 10): the centres are (400, 10) and (410, 0).
    let cases = [
        ("G3", "R10", [0.4, 0.01], FRAC_PI_2),
        ("G3", "R-10", [0.41, 0.0], 3.0 * FRAC_PI_2),
        ("G2", "R10", [0.41, 0.0], -FRAC_PI_2),
        ("G2", "R-10", [0.4, 0.01], -3.0 * FRAC_PI_2),
    ];
    for (code, radius, center, sweep) in cases {
        let arc_motion = motion(&format!("{code} X410 Y10 {radius} F600"));
        let (got_center, got_sweep) = arc(&arc_motion.pieces[0]);
        assert_near(got_center, center, 1e-12);
        assert!((got_sweep - sweep).abs() < 1e-9, "{code} {radius}: {got_sweep}");
    }
    // A half circle: the chord is the diameter.
    let (center, sweep) = arc(&motion("G3 X420 Y0 R10 F600").pieces[0]);
    assert_near(center, [0.41, 0.0], 1e-12);
    assert!((sweep - PI).abs() < 1e-6);
}

#[test]
fn incremental_moves_start_at_the_tip() {
    let square = motion("G91 G1 X10 F600\nY10\nX-10 Y-10\nG90 X400 Y20");
    let ends: Vec<[f64; 2]> = square.pieces.iter().map(Piece::to_m).collect();
    let expected = [[0.41, 0.0], [0.41, 0.01], [0.4, 0.0], [0.4, 0.02]];
    for (end, expected) in ends.iter().zip(expected) {
        assert_near(*end, expected, 1e-12);
    }
    assert_eq!(square.start_m, START_M);
    // An axis left out stays where it is.
    assert_near(motion("G1 Y30 F600").pieces[0].to_m(), [0.4, 0.03], 1e-12);
}

#[test]
fn blend_tolerance_from_g64() {
    assert_eq!(motion("G64 P0.05\nG1 X410 F600\nY10").blend_tolerance_m, Some(5e-5));
    for text in ["G64\nG1 X410 F600", "G64 P0\nG1 X410 F600", "G1 X410 F600"] {
        assert_eq!(motion(text).blend_tolerance_m, Some(1e-4), "{text}");
    }
    // A new tolerance starts a new motion.
    assert_eq!(motions(&parse("G1 X410 F600\nG64 P1 X420")).len(), 2);
}

#[test]
fn exact_stop_makes_every_piece_its_own_motion() {
    let program = parse("G61\nG1 X410 F600\nY10\nG3 X400 Y20 I-10 J0");
    let all = motions(&program);
    assert_eq!(all.len(), 3);
    for m in &all {
        assert_eq!((m.pieces.len(), m.blend_tolerance_m), (1, None));
    }
    assert_eq!(all[1].start_m, all[0].end_m());
    // G61.1 is LinuxCNC's exact stop too; G64 goes back to blending.
    assert_eq!(motions(&parse("G61.1\nG1 X410 F600\nY10\nG64 X420\nY20")).len(), 3);
}

#[test]
fn dwell_stops_between_motions() {
    let program = parse("G1 X410 F600\nG4 P0.5\nG1 X420");
    let [ProgramStep::Move(_), ProgramStep::Dwell { duration_s, line }, ProgramStep::Move(_)] = program.steps[..]
    else {
        panic!("{program:?}");
    };
    assert_eq!((duration_s, line), (0.5, 2));
}

#[test]
fn comments_line_numbers_percent_case_and_spaces() {
    let text = "%\n(a whole-line comment)\n\n; another\nn10 g 1 x 4 1 0 (inline) y 0 f 6 0 0 ; to the end\nN20G1X+420Y.5\n%\nG1 X0 ( after the closing % )";
    let lines = motion(text);
    assert_eq!(lines.speed_m_s, 0.01);
    assert_near(lines.pieces[0].to_m(), [0.41, 0.0], 1e-12);
    assert_near(lines.pieces[1].to_m(), [0.42, 0.0005], 1e-12);
    assert_eq!(lines.pieces[1].line(), 6);
    // Whitespace inside a number is ignored too, as LinuxCNC.
    assert_near(motion("G1 X4 2 0.5 F600").pieces[0].to_m(), [0.4205, 0.0], 1e-12);
    // Windows line ends.
    assert_eq!(motion("G1 X410 F600\r\nX420\r\n").pieces.len(), 2);
}

#[test]
fn feed_is_modal_and_a_new_feed_starts_a_new_motion() {
    let program = parse("G1 X410 F600\nX420\nF1200\nX430\nG2 X440 Y0 I5\nF1200 G1 X450");
    let all = motions(&program);
    assert_eq!(all.iter().map(|m| m.pieces.len()).collect::<Vec<_>>(), [2, 3]);
    assert_eq!((all[0].speed_m_s, all[1].speed_m_s), (0.01, 0.02));
    // F on a rapid's line carries over to the feed moves after it.
    assert_eq!(motion("G0 X410 F3000\nG1 X420").speed_m_s, 0.05);
}

#[test]
fn program_ends_at_m2_or_m30() {
    for end in ["M2", "M30", "m30"] {
        let text = format!("G1 X410 F600\n{end}\nG1 X500 (unclosed\nQ7 garbage");
        assert_eq!(motion(&text).pieces.len(), 1, "{end}");
    }
    // A move on the M2 line is made first.
    assert_eq!(motion("G1 X410 F600 M2").pieces.len(), 1);
    // Without M2: ends at the last line.
    assert_eq!(motion("G1 X410 F600\nX420").pieces.len(), 2);
}

#[test]
fn moves_to_where_the_tip_is_are_dropped() {
    assert!(parse("G0 X400 Y0\nG1 X400 F600").steps.is_empty());
    // 0.35 m is not 350 mm exactly in binary; the circle from the tip is still a full one.
    let start = [0.35, 0.07];
    let program = Program::parse("G0 X350 Y70\nG3 X350 Y70 I10 F600", start).unwrap();
    let [ProgramStep::Move(circle)] = &program.steps[..] else { panic!("{program:?}") };
    assert_eq!(arc(&circle.pieces[0]).1, TAU);
}

#[test]
fn g0_alone_sets_the_motion_mode() {
    let program = parse("G0\nX410");
    assert!(matches!(program.steps[..], [ProgramStep::Rapid { line: 2, .. }]));
}

#[test]
fn arc_end_tolerance_as_linuxcnc() {
    // Radius 1 mm: 0.0019 mm off is within 0.002 mm; 0.003 mm is more than it and 0.1 %.
    assert_eq!(motion("G3 X398.0019 Y0 I-1 F600").pieces.len(), 1);
    assert!(matches!(refusal("G3 X397.997 Y0 I-1 F600").problem, GcodeProblem::ArcRadiusMismatch { .. }));
    // Radius 100 mm: 0.05 mm is within 0.1 %; 0.25 mm is more than 100 × 0.002 mm.
    assert_eq!(motion("G3 X200.05 Y0 I-100 F600").pieces.len(), 1);
    assert!(matches!(refusal("G3 X199.75 Y0 I-100 F600").problem, GcodeProblem::ArcRadiusMismatch { .. }));
}

/// Each refused program with the line and column and what is wrong.
#[test]
fn refusals_name_line_and_column() {
    use GcodeProblem as P;
    let unsupported = |what: &str, why: &'static str| P::Unsupported { what: what.into(), why };
    let cases: Vec<(&str, usize, usize, GcodeProblem)> = vec![
        ("G1 X410 F600\nG1 (oops X2", 2, 4, P::UnclosedComment),
        ("(a (b) c)", 1, 4, P::NestedComment),
        ("G0 X400 Z5", 1, 9, unsupported("Z", "the arm moves in the XY plane")),
        ("G0 A5", 1, 4, unsupported("A", "the arm has only the X and Y axes")),
        ("G21\n  G20", 2, 3, unsupported("G20 (inches)", "use G21 (millimetres)")),
        ("G17\nG18", 2, 1, unsupported("G18", "the arm moves in the XY plane (G17)")),
        ("G90.1", 1, 1, unsupported("G90.1", "I and J are offsets from the arc's start (G91.1)")),
        ("M0", 1, 1, unsupported("M0", "the program cannot pause")),
        ("/G0 X410", 1, 1, unsupported("block delete `/`", "remove the line or the `/`")),
        ("G5 X1", 1, 1, P::UnknownCode { letter: 'G', number: 5.0 }),
        ("G1.5", 1, 1, P::UnknownCode { letter: 'G', number: 1.5 }),
        ("M3", 1, 1, P::UnknownCode { letter: 'M', number: 3.0 }),
        ("G0 X400 Q1", 1, 9, P::UnknownLetter('Q')),
        ("G0 G1", 1, 4, P::ModalConflict { first: "G0".into(), second: "G1".into(), group: "motion" }),
        ("G90 G91", 1, 5, P::ModalConflict { first: "G90".into(), second: "G91".into(), group: "distance mode" }),
        ("G0 X1 X2", 1, 7, P::RepeatedWord('X')),
        ("G1 X410", 1, 1, P::NoFeed),
        ("G0 X410\nG1\n X420", 3, 2, P::NoFeed),
        ("G1 X410 F0", 1, 9, P::FeedNotPositive(0.0)),
        ("G1 X410 F-5", 1, 9, P::FeedNotPositive(-5.0)),
        ("G3 X389 Y0 I-5 F600", 1, 12, P::ArcRadiusMismatch { start_mm: 5.0, end_mm: 6.0 }),
        ("G2 X420 Y0 R5 F600", 1, 12, P::ArcRadiusTooSmall { radius_mm: 5.0, chord_mm: 20.0 }),
        ("G2 X410 Y10 F600", 1, 1, P::ArcWithoutCentre("G2")),
        ("G3 X410 F600\nY10", 1, 1, P::ArcWithoutCentre("G3")),
        ("G2 I5 F600", 1, 1, P::ArcWithoutEnd("G2")),
        ("G2 X400 Y0 R5 F600", 1, 12, P::ClosedRadiusArc),
        ("G2 X410 Y0 I5 R5 F600", 1, 15, P::ArcBothForms),
        ("G2 X410 Y0 I0 J0 F600", 1, 12, P::ZeroRadiusArc),
        ("G1 X410 I5 F600", 1, 9, P::ArcWordWithoutArc('I')),
        ("R5", 1, 1, P::ArcWordWithoutArc('R')),
        ("X410", 1, 1, P::AxisWithoutMotion('X')),
        ("G4 P1 Y5", 1, 7, P::AxisWithoutMotion('Y')),
        ("G0 X1.2.3", 1, 4, P::BadNumber { letter: 'X', text: "1.2.3".into() }),
        ("G0 X-", 1, 4, P::BadNumber { letter: 'X', text: "-".into() }),
        ("G0 X", 1, 4, P::MissingNumber('X')),
        ("G0 X Y1", 1, 4, P::MissingNumber('X')),
        ("G0 X10000000", 1, 4, P::NumberTooLarge { letter: 'X', text: "10000000".into() }),
        ("G0 X1 #1", 1, 7, P::UnexpectedCharacter('#')),
        ("G4 P-1", 1, 4, P::NegativeDwell(-1.0)),
        ("G4", 1, 1, P::DwellWithoutP),
        ("G64 P-0.1", 1, 5, P::NegativeBlendTolerance(-0.1)),
        ("G1 X410 P1 F600", 1, 9, P::PWithoutUse),
        ("G0 N10 X1", 1, 4, P::LineNumberNotFirst),
        ("G0 X410\n%", 2, 1, P::MisplacedPercent),
        ("%\nG0 X410\n", 2, 1, P::NoClosingPercent),
    ];
    for (text, line, column, problem) in cases {
        let error = refusal(text);
        assert_eq!((error.line, error.column, &error.problem), (line, column, &problem), "{text:?}: {error}");
    }
}

#[test]
fn messages_read_as_the_brief_shows() {
    let error = refusal("G21 G90\nG1 X410 F600\n\n\n\n\n    G2 X420 Y0 F600");
    assert_eq!(error.to_string(), "line 7, column 5: G2 needs I and J or R");
    assert_eq!(refusal("G20").to_string(), "line 1, column 1: G20 (inches) is not supported: use G21 (millimetres)");
    assert_eq!(refusal("G1 X410").to_string(), "line 1, column 1: no feed rate: give F before the first G1/G2/G3");
}

#[test]
fn sample_follows_every_move_with_its_line() {
    let program = parse(EXAMPLES[1].1);
    let points = program.sample(1e-3);
    // The rapid from the tip is line 6, the circle line 7.
    assert_eq!(points[0], (6, START_M));
    let circle: Vec<[f64; 2]> = points.iter().filter(|(line, _)| *line == 7).map(|(_, p)| *p).collect();
    assert!(circle.len() >= (TAU * 80.0) as usize);
    for pair in circle.windows(2) {
        assert_near(pair[0], pair[1], 1e-3 + 1e-12);
    }
    for p in &circle {
        assert!(((p[0] - 0.45).hypot(p[1] - 0.05) - 0.08).abs() < 1e-12);
    }
    assert_near(*circle.last().unwrap(), [0.53, 0.05], 1e-12);
    // A step that is no step gives the ends only: the rapid's and the circle's.
    for step in [0.0, -1.0, f64::NAN] {
        assert_eq!(program.sample(step).len(), 4);
    }
}

#[test]
fn segments_end_where_the_pieces_do() {
    for (name, text) in EXAMPLES {
        for m in motions(&parse(text)) {
            for (segment, piece) in m.segments().iter().zip(&m.pieces) {
                let end = segment.at(segment.length_m()).position;
                assert_near([end.x, end.y], piece.to_m(), 1e-9);
                assert!(segment.length_m() > 0.0, "{name}");
            }
        }
    }
}

#[test]
fn examples_stay_in_the_arms_comfortable_reach() {
    for (name, text) in EXAMPLES {
        let program = Program::parse(text, [0.45, 0.0]).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(!motions(&program).is_empty(), "{name}");
        for (line, p) in program.sample(1e-3) {
            let reach = p[0].hypot(p[1]);
            assert!((0.3..=0.8).contains(&reach), "{name} line {line}: {p:?} is {reach} m from the base");
        }
    }
    let paper = motion(EXAMPLES[2].1);
    assert_eq!((paper.speed_m_s, paper.blend_tolerance_m), (2.0, None));
    assert!((paper.pieces[0].length_m(paper.start_m) - 0.8).abs() < 1e-8);
}

/// A program made of any characters is read or refused, never a panic, and a refusal points
/// into the text.
fn parses_or_refuses(text: &str) {
    if let Err(error) = Program::parse(text, START_M) {
        let lines: Vec<&str> = text.lines().collect();
        assert!(error.line >= 1 && error.line <= lines.len().max(1), "{text:?}: {error}");
        let length = lines.get(error.line - 1).map_or(0, |l| l.chars().count());
        assert!(error.column >= 1 && error.column <= length.max(1), "{text:?}: {error}");
    }
}

#[test]
fn garbage_is_refused_without_a_panic() {
    let printable: String = (' '..='~').collect();
    parses_or_refuses(&printable);
    for c in printable.chars() {
        parses_or_refuses(&c.to_string());
        parses_or_refuses(&format!("G1 X410 F600 {c}"));
        parses_or_refuses(&format!("{c}1"));
    }
    // Random lines from the characters G-code is made of, and some it is not.
    let alphabet: Vec<char> = "GMXYZIJRFPN0123456789.+- \t()%;/#[]éq\u{0}".chars().collect();
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut random = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for _ in 0..2000 {
        let length = (random() % 40) as usize;
        let text: String = (0..length)
            .map(|_| if random() % 8 == 0 { '\n' } else { alphabet[(random() % alphabet.len() as u64) as usize] })
            .collect();
        parses_or_refuses(&text);
        parses_or_refuses(&format!("G1 F600\n{text}"));
    }
}

#[test]
fn every_prefix_of_the_examples_is_read_or_refused() {
    for (_, text) in EXAMPLES {
        for (end, _) in text.char_indices() {
            parses_or_refuses(&text[..end]);
        }
    }
}
