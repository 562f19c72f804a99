//! Geometric paths in the arm's plane, parameterised by arc length `s ∈ [0, L]`: straight
//! lines, circular arcs, and polylines whose corners are blended with tangent arcs. Each gives
//! the point `p(s)`, the unit tangent `p'(s)` and the curvature vector `p''(s)`.
//!
//! A [`Path`] is `Copy` with a fixed capacity of segments, so the controller can hold one and
//! sample it without allocating.

use crate::kinematics::Elbow;
use crate::Cartesian;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Most segments a path may have (a polyline of n points with every corner blended has
/// 2n − 3).
pub const MAX_SEGMENTS: usize = 32;

/// How far apart a piece's end and the next piece's start may be in [`Path::blended`] (m): a
/// G-code arc ends within 2 µm of its programmed end point, where the next piece starts.
pub const JOIN_TOLERANCE_M: f64 = 1e-5;

/// The largest change of direction where a piece meets an arc that [`Path::blended`] takes as
/// tangent (rad, 0.06°): the tip's velocity turns by 0.1 % of the speed there.
pub const TANGENT_TOLERANCE_RAD: f64 = 1e-3;

/// Why a path could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// A length or tolerance that must be positive and finite was not.
    #[error("{what} must be positive and finite, got {value}")]
    NotPositive {
        /// Which quantity.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// A coordinate or angle was NaN or infinite.
    #[error("{what} must be finite")]
    NotFinite {
        /// Which quantity.
        what: &'static str,
    },
    /// A line segment's direction is not a unit vector.
    #[error("a line segment's direction must be a unit vector; its length is {0}")]
    NotUnit(f64),
    /// An arc's start point is its centre.
    #[error("an arc's start point must differ from its centre")]
    ZeroRadius,
    /// A polyline needs a start and an end.
    #[error("a polyline needs at least 2 points, got {0}")]
    TooFewPoints(usize),
    /// Two consecutive polyline points coincide.
    #[error("polyline points {0} and {1} coincide")]
    CoincidentPoints(usize, usize),
    /// The polyline turns back on itself at a point; no tangent arc blends a cusp.
    #[error("the polyline reverses direction at point {0}")]
    Reversal(usize),
    /// Piece `0` does not start where the piece before it ends.
    #[error("piece {0} does not start where piece {prev} ends", prev = .0 - 1)]
    Gap(usize),
    /// The pieces before and after corner `0` (the start of piece `0`) meet at an angle, and
    /// one of them is an arc: only corners between two lines are blended.
    #[error("piece {0} meets an arc at an angle: only corners between lines are blended")]
    Corner(usize),
    /// More segments than a path holds.
    #[error("the path would have {0} segments; at most {MAX_SEGMENTS} are supported")]
    TooManySegments(usize),
    /// A path specification names a key that its kind does not use, or lacks one it needs.
    #[error("a {kind} path {problem} `{key}`")]
    Key {
        /// The path kind.
        kind: &'static str,
        /// "needs" or "does not take".
        problem: &'static str,
        /// The key.
        key: &'static str,
    },
}

fn positive(what: &'static str, value: f64) -> Result<f64, PathError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(PathError::NotPositive { what, value })
    }
}

/// Refuses an arc sweep that is not finite and positive in magnitude, or over one turn (but for
/// rounding: a full circle computed from its end points may come out a few ulps over 2π).
fn within_a_turn(sweep_rad: f64) -> Result<f64, PathError> {
    positive("arc sweep (rad)", sweep_rad.abs())?;
    let left_rad = 2.0 * PI - sweep_rad.abs();
    if left_rad < -1e-12 {
        return Err(PathError::NotPositive { what: "2π minus the arc sweep (rad)", value: left_rad });
    }
    Ok(sweep_rad)
}

fn finite_point(what: &'static str, p: Cartesian) -> Result<Cartesian, PathError> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(p)
    } else {
        Err(PathError::NotFinite { what })
    }
}

/// A point of a path with its first two derivatives by arc length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    /// `p(s)` (m).
    pub position: Cartesian,
    /// `p'(s)`, the unit tangent.
    pub tangent: Cartesian,
    /// `p''(s)`, the curvature vector (1/m): zero on a line, `−(p − c)/r²` on an arc.
    pub curvature: Cartesian,
}

/// One piece of a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Segment {
    /// A straight segment.
    Line {
        /// Start point (m).
        start: Cartesian,
        /// Unit direction.
        direction: Cartesian,
        /// Length (m).
        length_m: f64,
    },
    /// A circular arc.
    Arc {
        /// Centre (m).
        center: Cartesian,
        /// Radius (m).
        radius_m: f64,
        /// Angle of the start point about the centre (rad).
        start_angle_rad: f64,
        /// Angle swept, positive counter-clockwise (rad).
        sweep_rad: f64,
    },
}

impl Segment {
    /// Fills the unused slots of fixed-capacity arrays.
    const UNUSED: Segment =
        Segment::Line { start: Cartesian::new(0.0, 0.0), direction: Cartesian::new(1.0, 0.0), length_m: 0.0 };

    /// Refuses a segment with a coordinate that is not finite, a direction that is not a unit
    /// vector, a length or radius that is not positive, or a sweep of more than a turn.
    fn check(&self) -> Result<(), PathError> {
        match *self {
            Segment::Line { start, direction, length_m } => {
                finite_point("line start", start)?;
                // A NaN component makes the length NaN: refused too.
                let unit = (direction.norm() - 1.0).abs() < 1e-9;
                if !unit {
                    return Err(PathError::NotUnit(direction.norm()));
                }
                positive("line length (m)", length_m).map(drop)
            }
            Segment::Arc { center, radius_m, start_angle_rad, sweep_rad } => {
                finite_point("arc centre", center)?;
                positive("arc radius (m)", radius_m)?;
                if !start_angle_rad.is_finite() {
                    return Err(PathError::NotFinite { what: "arc start angle" });
                }
                within_a_turn(sweep_rad).map(drop)
            }
        }
    }

    /// Length (m).
    pub fn length_m(&self) -> f64 {
        match *self {
            Segment::Line { length_m, .. } => length_m,
            Segment::Arc { radius_m, sweep_rad, .. } => radius_m * sweep_rad.abs(),
        }
    }

    /// The point at distance `s` from the segment's start (clamped to the segment).
    pub fn at(&self, s: f64) -> PathPoint {
        let s = s.clamp(0.0, self.length_m());
        match *self {
            Segment::Line { start, direction, .. } => {
                PathPoint { position: start + direction * s, tangent: direction, curvature: Cartesian::zeros() }
            }
            Segment::Arc { center, radius_m, start_angle_rad, sweep_rad } => {
                let turn = sweep_rad.signum();
                let (sin, cos) = (start_angle_rad + turn * s / radius_m).sin_cos();
                let radial = Cartesian::new(cos, sin);
                PathPoint {
                    position: center + radial * radius_m,
                    tangent: Cartesian::new(-sin, cos) * turn,
                    curvature: -radial / radius_m,
                }
            }
        }
    }

    /// Distance along the segment of the point nearest to `p` (m, within the segment).
    pub fn nearest(&self, p: &Cartesian) -> f64 {
        match *self {
            Segment::Line { start, direction, length_m } => (p - start).dot(&direction).clamp(0.0, length_m),
            Segment::Arc { center, radius_m, start_angle_rad, sweep_rad } => {
                let d = p - center;
                if d.norm() == 0.0 {
                    return 0.0;
                }
                // Angle of p from the start, measured in the sweep's direction, in [0, 2π).
                let from_start = (sweep_rad.signum() * (d.y.atan2(d.x) - start_angle_rad)).rem_euclid(2.0 * PI);
                let sweep = sweep_rad.abs();
                if from_start <= sweep {
                    from_start * radius_m
                } else if from_start - sweep < 2.0 * PI - from_start {
                    // Past the end rather than before the start.
                    sweep * radius_m
                } else {
                    0.0
                }
            }
        }
    }
}

/// A path: a chain of tangent-continuous (for blended polylines) or arbitrary segments, by
/// arc length from its start.
///
/// paper-line, and a quarter circle of radius 0.2 m about the origin:
///
/// ```
/// use scarad_control::{Cartesian, Path};
/// let line = Path::line(Cartesian::new(0.4, 0.4), Cartesian::new(18.0, -80.0), 0.8).unwrap();
/// assert!((line.length_m() - 0.8).abs() < 1e-12);
/// let half = line.at(0.4);
/// assert!(half.curvature.norm() == 0.0 && (half.tangent.norm() - 1.0).abs() < 1e-12);
/// // A point 2 mm beside the line's middle is 0.4 m along it and 2 mm from it.
/// let normal = Cartesian::new(-half.tangent.y, half.tangent.x);
/// let beside = half.position + normal * 2e-3;
/// assert!((line.nearest(&beside) - 0.4).abs() < 1e-9 && (line.distance(&beside) - 2e-3).abs() < 1e-12);
///
/// let arc = Path::arc(Cartesian::new(0.2, 0.0), Cartesian::new(0.0, 0.0), std::f64::consts::FRAC_PI_2).unwrap();
/// assert!((arc.length_m() - 0.2 * std::f64::consts::FRAC_PI_2).abs() < 1e-12);
/// assert!((arc.end() - Cartesian::new(0.0, 0.2)).norm() < 1e-12);
/// // p'' points to the centre with magnitude 1/r.
/// assert!((arc.at(0.1).curvature.norm() - 5.0).abs() < 1e-9);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Path {
    segments: [Segment; MAX_SEGMENTS],
    /// Arc length at each segment's start (m).
    offsets_m: [f64; MAX_SEGMENTS],
    count: usize,
    length_m: f64,
}

impl Path {
    fn from_segments(segments: &[Segment]) -> Result<Path, PathError> {
        if segments.len() > MAX_SEGMENTS {
            return Err(PathError::TooManySegments(segments.len()));
        }
        let mut path =
            Path { segments: [Segment::UNUSED; MAX_SEGMENTS], offsets_m: [0.0; MAX_SEGMENTS], count: 0, length_m: 0.0 };
        for segment in segments {
            path.segments[path.count] = *segment;
            path.offsets_m[path.count] = path.length_m;
            path.length_m += segment.length_m();
            path.count += 1;
        }
        Ok(path)
    }

    /// The straight line from `start` along `direction` (any length) for `length_m`.
    pub fn line(start: Cartesian, direction: Cartesian, length_m: f64) -> Result<Path, PathError> {
        let start = finite_point("line start", start)?;
        let norm = positive("line direction length", direction.norm())?;
        let length_m = positive("line length (m)", length_m)?;
        Path::from_segments(&[Segment::Line { start, direction: direction / norm, length_m }])
    }

    /// The circular arc from `start` about `center` through `sweep_rad` (positive
    /// counter-clockwise, at most one full turn).
    pub fn arc(start: Cartesian, center: Cartesian, sweep_rad: f64) -> Result<Path, PathError> {
        let start = finite_point("arc start", start)?;
        let center = finite_point("arc centre", center)?;
        within_a_turn(sweep_rad)?;
        let r = start - center;
        if r.norm() == 0.0 {
            return Err(PathError::ZeroRadius);
        }
        Path::from_segments(&[Segment::Arc { center, radius_m: r.norm(), start_angle_rad: r.y.atan2(r.x), sweep_rad }])
    }

    /// The polyline through `points`, each interior corner replaced by the tangent arc that
    /// passes `blend_tolerance_m` from the corner point. Where the neighbouring segments are
    /// too short for that arc, the arc is made smaller (it then passes closer to the corner):
    /// each arc uses at most half of each segment next to it.
    pub fn polyline(points: &[Cartesian], blend_tolerance_m: f64) -> Result<Path, PathError> {
        if points.len() < 2 {
            return Err(PathError::TooFewPoints(points.len()));
        }
        let legs = points.len() - 1;
        if legs > MAX_SEGMENTS {
            return Err(PathError::TooManySegments(legs));
        }
        let mut lines = [Segment::UNUSED; MAX_SEGMENTS];
        for i in 0..legs {
            let (a, b) = (finite_point("polyline point", points[i])?, finite_point("polyline point", points[i + 1])?);
            let d = b - a;
            if d.norm() == 0.0 {
                return Err(PathError::CoincidentPoints(i, i + 1));
            }
            lines[i] = Segment::Line { start: a, direction: d / d.norm(), length_m: d.norm() };
        }
        Path::blended(&lines[..legs], blend_tolerance_m)
    }

    /// The chain of `pieces`, each starting where the one before ends (within
    /// [`JOIN_TOLERANCE_M`]), with every corner between two lines replaced by the tangent arc
    /// that passes `blend_tolerance_m` from the corner point (made smaller where the lines are
    /// short, as in [`Path::polyline`]). A corner next to an arc is not blended: it must be
    /// tangent within [`TANGENT_TOLERANCE_RAD`], or the chain is refused with
    /// [`PathError::Corner`] naming it, for the caller to stop there instead.
    pub fn blended(pieces: &[Segment], blend_tolerance_m: f64) -> Result<Path, PathError> {
        let tolerance = positive("blend tolerance (m)", blend_tolerance_m)?;
        let n = pieces.len();
        if n == 0 {
            return Err(PathError::TooFewPoints(0));
        }
        if n > MAX_SEGMENTS {
            return Err(PathError::TooManySegments(n));
        }
        for piece in pieces {
            piece.check()?;
        }
        // How far the corner before each piece (index k: between k − 1 and k) cuts into the
        // pieces on either side (m), and the fillet arc's radius and turn there.
        let mut cut = [0.0; MAX_SEGMENTS + 1];
        let mut fillets = [None; MAX_SEGMENTS + 1];
        for k in 1..n {
            let (before, after) = (pieces[k - 1].at(f64::INFINITY), pieces[k].at(0.0));
            if (before.position - after.position).norm() > JOIN_TOLERANCE_M {
                return Err(PathError::Gap(k));
            }
            let (a, b) = (before.tangent, after.tangent);
            let turn = (a.x * b.y - a.y * b.x).atan2(a.dot(&b));
            let lines = matches!((pieces[k - 1], pieces[k]), (Segment::Line { .. }, Segment::Line { .. }));
            if PI - turn.abs() < 1e-6 {
                return Err(PathError::Reversal(k));
            }
            if !lines {
                if turn.abs() > TANGENT_TOLERANCE_RAD {
                    return Err(PathError::Corner(k));
                }
                continue;
            }
            if turn.abs() < 1e-9 {
                continue;
            }
            let half = 0.5 * turn.abs();
            // Distance from the corner to the arc's midpoint is r (1/cos(φ/2) − 1).
            let by_tolerance = tolerance / (1.0 / half.cos() - 1.0);
            let by_room = 0.5 * pieces[k - 1].length_m().min(pieces[k].length_m()) / half.tan();
            let radius = by_tolerance.min(by_room);
            cut[k] = radius * half.tan();
            fillets[k] = Some((radius, turn));
        }
        let mut segments = [Segment::UNUSED; MAX_SEGMENTS];
        let mut count = 0;
        let mut push = |segment: Segment| -> Result<(), PathError> {
            if count == MAX_SEGMENTS {
                return Err(PathError::TooManySegments(count + 1));
            }
            segments[count] = segment;
            count += 1;
            Ok(())
        };
        for (i, piece) in pieces.iter().enumerate() {
            match *piece {
                Segment::Line { start, direction, length_m } => {
                    let length = length_m - cut[i] - cut[i + 1];
                    if length > 1e-12 {
                        push(Segment::Line { start: start + direction * cut[i], direction, length_m: length })?;
                    }
                }
                arc @ Segment::Arc { .. } => push(arc)?,
            }
            if let (Some((radius, turn)), Segment::Line { direction: a, .. }) = (fillets[i + 1], *piece) {
                // The centre is on the inside of the turn, at r from the arc's start point. The
                // corner is the next line's start, as given (a polyline's point, exactly).
                let inward = Cartesian::new(-a.y, a.x) * turn.signum();
                let corner = pieces[i + 1].at(0.0).position;
                let arc_start = corner - a * cut[i + 1];
                let center = arc_start + inward * radius;
                let r = arc_start - center;
                push(Segment::Arc { center, radius_m: radius, start_angle_rad: r.y.atan2(r.x), sweep_rad: turn })?;
            }
        }
        Path::from_segments(&segments[..count])
    }

    /// The segments, in order.
    pub fn segments(&self) -> &[Segment] {
        &self.segments[..self.count]
    }

    /// Total length `L` (m).
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// Start point (m).
    pub fn start(&self) -> Cartesian {
        self.at(0.0).position
    }

    /// End point (m).
    pub fn end(&self) -> Cartesian {
        self.at(self.length_m).position
    }

    /// The point and derivatives at arc length `s` (clamped to `[0, L]`).
    pub fn at(&self, s: f64) -> PathPoint {
        let i = self.offsets_m[..self.count].partition_point(|&o| o <= s).saturating_sub(1);
        self.segments[i].at(s - self.offsets_m[i])
    }

    /// Arc length of the path point nearest to `p` (m).
    pub fn nearest(&self, p: &Cartesian) -> f64 {
        let mut best = (f64::INFINITY, 0.0);
        for (segment, offset) in self.segments().iter().zip(&self.offsets_m) {
            let s = segment.nearest(p);
            let d = (segment.at(s).position - p).norm_squared();
            if d < best.0 {
                best = (d, offset + s);
            }
        }
        best.1
    }

    /// Distance from `p` to the nearest point of the path (m).
    pub fn distance(&self, p: &Cartesian) -> f64 {
        (self.at(self.nearest(p)).position - p).norm()
    }

    /// How far `p` is beyond the end, along the end tangent, when the end is the path's
    /// nearest point to it (m; 0 otherwise).
    pub fn past_end(&self, p: &Cartesian) -> f64 {
        if self.nearest(p) < self.length_m {
            return 0.0;
        }
        let end = self.at(self.length_m);
        (p - end.position).dot(&end.tangent).max(0.0)
    }
}

/// Which kind of path a [`PathSpec`] describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PathKind {
    /// `start_m`, `direction`, `length_m`.
    Line,
    /// `start_m`, `center_m`, `sweep_deg`.
    Arc,
    /// `points_m`, `blend_tolerance_m`.
    Polyline,
}

impl PathKind {
    fn name(self) -> &'static str {
        match self {
            PathKind::Line => "line",
            PathKind::Arc => "arc",
            PathKind::Polyline => "polyline",
        }
    }
}

/// A path as written in scenario files and daemon requests: its kind, the keys of that kind,
/// and the elbow the arm follows it on.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PathSpec {
    /// `line`, `arc` or `polyline`.
    pub kind: PathKind,
    /// Which inverse-kinematics solution the arm follows the path on.
    pub elbow: Elbow,
    /// Line and arc: start point (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_m: Option<[f64; 2]>,
    /// Line: direction (any length).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<[f64; 2]>,
    /// Line: length (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_m: Option<f64>,
    /// Arc: centre (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_m: Option<[f64; 2]>,
    /// Arc: angle swept, positive counter-clockwise (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_deg: Option<f64>,
    /// Polyline: the points (m), the first being the start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points_m: Option<Vec<[f64; 2]>>,
    /// Polyline: largest distance of a blended corner from its point (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blend_tolerance_m: Option<f64>,
}

impl PathSpec {
    /// The path this describes. A key of another kind is an error, as is a missing one.
    pub fn build(&self) -> Result<Path, PathError> {
        let kind = self.kind.name();
        let present = [
            ("start_m", self.start_m.is_some()),
            ("direction", self.direction.is_some()),
            ("length_m", self.length_m.is_some()),
            ("center_m", self.center_m.is_some()),
            ("sweep_deg", self.sweep_deg.is_some()),
            ("points_m", self.points_m.is_some()),
            ("blend_tolerance_m", self.blend_tolerance_m.is_some()),
        ];
        let needed: &[&str] = match self.kind {
            PathKind::Line => &["start_m", "direction", "length_m"],
            PathKind::Arc => &["start_m", "center_m", "sweep_deg"],
            PathKind::Polyline => &["points_m", "blend_tolerance_m"],
        };
        for (key, is_present) in present {
            match (needed.contains(&key), is_present) {
                (true, false) => return Err(PathError::Key { kind, problem: "needs", key }),
                (false, true) => return Err(PathError::Key { kind, problem: "does not take", key }),
                _ => {}
            }
        }
        let point = |p: [f64; 2]| Cartesian::new(p[0], p[1]);
        // The keys were checked above, so the unwraps hold.
        match self.kind {
            PathKind::Line => {
                Path::line(point(self.start_m.unwrap()), point(self.direction.unwrap()), self.length_m.unwrap())
            }
            PathKind::Arc => Path::arc(
                point(self.start_m.unwrap()),
                point(self.center_m.unwrap()),
                self.sweep_deg.unwrap().to_radians(),
            ),
            PathKind::Polyline => {
                let points: Vec<Cartesian> = self.points_m.as_deref().unwrap().iter().map(|p| point(*p)).collect();
                Path::polyline(&points, self.blend_tolerance_m.unwrap())
            }
        }
    }

    /// A line path's specification.
    pub fn line(start: Cartesian, direction: Cartesian, length_m: f64, elbow: Elbow) -> PathSpec {
        PathSpec {
            kind: PathKind::Line,
            elbow,
            start_m: Some([start.x, start.y]),
            direction: Some([direction.x, direction.y]),
            length_m: Some(length_m),
            center_m: None,
            sweep_deg: None,
            points_m: None,
            blend_tolerance_m: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn p(x: f64, y: f64) -> Cartesian {
        Cartesian::new(x, y)
    }

    /// Central differences of the position and tangent against the analytic derivatives,
    /// away from segment joints (where p'' jumps).
    fn check_derivatives(path: &Path) {
        let h = 1e-5;
        let joints: Vec<f64> = path.offsets_m[..path.count].to_vec();
        let n = 400;
        for k in 1..n {
            let s = path.length_m() * k as f64 / n as f64;
            if joints.iter().any(|j| (s - j).abs() < 2.0 * h) {
                continue;
            }
            let (a, b, c) = (path.at(s - h), path.at(s), path.at(s + h));
            let dp = (c.position - a.position) / (2.0 * h);
            let ddp = (c.tangent - a.tangent) / (2.0 * h);
            assert!((dp - b.tangent).norm() < 1e-6, "p' at {s}: fd {dp} vs {}", b.tangent);
            assert!((b.tangent.norm() - 1.0).abs() < 1e-12, "tangent not unit at {s}");
            assert!(
                (ddp - b.curvature).norm() < 1e-4 * (1.0 + b.curvature.norm()),
                "p'' at {s}: fd {ddp} vs {}",
                b.curvature
            );
        }
    }

    /// Position and tangent are continuous along the path (blended corners are G1).
    fn check_continuity(path: &Path, tangent_continuous: bool) {
        for (i, o) in path.offsets_m[1..path.count].iter().enumerate() {
            let (before, after) = (path.segments[i].at(f64::INFINITY), path.segments[i + 1].at(0.0));
            assert!((before.position - after.position).norm() < 1e-12, "gap at {o}");
            if tangent_continuous {
                assert!((before.tangent - after.tangent).norm() < 1e-9, "kink at {o}");
            }
            let _ = o;
        }
    }

    #[test]
    fn line_and_arc_derivatives_match_finite_differences() {
        let line = Path::line(p(0.4, 0.4), p(18.0, -80.0), 0.8).unwrap();
        check_derivatives(&line);
        assert!((line.end() - (p(0.4, 0.4) + p(18.0, -80.0).normalize() * 0.8)).norm() < 1e-15);
        for sweep in [PI / 2.0, -PI / 2.0, 1.9 * PI] {
            let arc = Path::arc(p(0.5, 0.0), p(0.3, 0.0), sweep).unwrap();
            check_derivatives(&arc);
            assert!((arc.length_m() - 0.2 * sweep.abs()).abs() < 1e-12);
            assert!((arc.at(0.1).position - p(0.3, 0.0)).norm() - 0.2 < 1e-12);
        }
        // A counter-clockwise quarter from (0.5, 0) about (0.3, 0) ends at (0.3, 0.2).
        let quarter = Path::arc(p(0.5, 0.0), p(0.3, 0.0), PI / 2.0).unwrap();
        assert!((quarter.end() - p(0.3, 0.2)).norm() < 1e-12);
        assert!((quarter.at(0.0).tangent - p(0.0, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn blended_polyline_keeps_its_corners_within_the_tolerance() {
        let points = [p(0.3, 0.3), p(0.6, 0.3), p(0.6, 0.0), p(0.3, -0.2)];
        let tol = 0.005;
        let path = Path::polyline(&points, tol).unwrap();
        assert_eq!(path.segments().len(), 5);
        check_derivatives(&path);
        check_continuity(&path, true);
        assert_eq!(path.start(), points[0]);
        assert!((path.end() - points[3]).norm() < 1e-12);
        for corner in &points[1..3] {
            let d = path.distance(corner);
            assert!((d - tol).abs() < 1e-9, "corner {corner} is {d} from the path");
        }
        // Shorter than the polyline by the corner cuts.
        let raw: f64 = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        assert!(path.length_m() < raw && path.length_m() > raw - 0.02);
    }

    /// A slot: two lines joined by tangent half circles, and a corner blended between two of
    /// its lines; the arcs are kept as they are, the lines' corner is cut.
    #[test]
    fn blended_chain_keeps_tangent_arcs_and_blends_line_corners() {
        let line = |from: Cartesian, to: Cartesian| Segment::Line {
            start: from,
            direction: (to - from).normalize(),
            length_m: (to - from).norm(),
        };
        let half_turn = |center: Cartesian, start_angle_rad: f64| Segment::Arc {
            center,
            radius_m: 0.05,
            start_angle_rad,
            sweep_rad: PI,
        };
        let slot = [
            line(p(0.3, -0.05), p(0.5, -0.05)),
            half_turn(p(0.5, 0.0), -PI / 2.0),
            line(p(0.5, 0.05), p(0.4, 0.05)),
            line(p(0.4, 0.05), p(0.4, 0.15)),
        ];
        // Fillets of a few millimetres are beyond the finite differences' accuracy.
        let tol = 0.01;
        let path = Path::blended(&slot, tol).unwrap();
        assert_eq!(path.segments().len(), 5, "{:?}", path.segments());
        check_derivatives(&path);
        check_continuity(&path, true);
        assert_eq!(path.segments()[1], slot[1]);
        assert!((path.distance(&p(0.4, 0.05)) - tol).abs() < 1e-9);
        assert!((path.end() - p(0.4, 0.15)).norm() < 1e-12);
        // The same through `polyline` and `blended`.
        let points = [p(0.3, 0.3), p(0.6, 0.3), p(0.6, 0.0)];
        let lines = [line(points[0], points[1]), line(points[1], points[2])];
        assert_eq!(Path::polyline(&points, tol).unwrap(), Path::blended(&lines, tol).unwrap());

        // A line meeting the arc at a right angle is a corner; a gap is a gap.
        let kinked = [slot[0], half_turn(p(0.55, -0.05), PI)];
        assert_eq!(Path::blended(&kinked, tol).unwrap_err(), PathError::Corner(1));
        let apart = [slot[0], line(p(0.5, -0.049), p(0.6, -0.049))];
        assert_eq!(Path::blended(&apart, tol).unwrap_err(), PathError::Gap(1));
        let back = [slot[0], line(p(0.5, -0.05), p(0.4, -0.05))];
        assert_eq!(Path::blended(&back, tol).unwrap_err(), PathError::Reversal(1));
        let bad = [Segment::Line { start: p(0.3, 0.0), direction: p(2.0, 0.0), length_m: 0.1 }];
        assert_eq!(Path::blended(&bad, tol).unwrap_err(), PathError::NotUnit(2.0));
        // 17 lines zig-zagging need 33 segments with their fillets: one more than a path holds.
        let corners: Vec<Cartesian> = (0..18).map(|i| p(0.3 + 0.01 * i as f64, 0.01 * (i % 2) as f64)).collect();
        let zigzag: Vec<Segment> = corners.windows(2).map(|w| line(w[0], w[1])).collect();
        assert_eq!(Path::blended(&zigzag, 1e-4).unwrap_err(), PathError::TooManySegments(33));
        assert_eq!(Path::blended(&zigzag[..16], 1e-4).unwrap().segments().len(), 31);
    }

    #[test]
    fn short_legs_shrink_the_blend_instead_of_overlapping() {
        let points = [p(0.3, 0.3), p(0.31, 0.3), p(0.31, 0.29)];
        let path = Path::polyline(&points, 0.05).unwrap();
        check_continuity(&path, true);
        // Each arc uses at most half of each leg: the lines keep half their length.
        let Segment::Line { length_m, .. } = path.segments()[0] else { panic!() };
        assert!((length_m - 0.005).abs() < 1e-12, "{length_m}");
        assert!(path.distance(&points[1]) < 0.05);
    }

    #[test]
    fn bad_polylines_and_specs_are_rejected_with_reasons() {
        assert_eq!(Path::polyline(&[p(0.0, 0.0)], 0.01).unwrap_err(), PathError::TooFewPoints(1));
        assert_eq!(Path::polyline(&[p(0.0, 0.0), p(0.0, 0.0)], 0.01).unwrap_err(), PathError::CoincidentPoints(0, 1));
        assert_eq!(Path::polyline(&[p(0.0, 0.0), p(1.0, 0.0), p(0.5, 0.0)], 0.01).unwrap_err(), PathError::Reversal(1));
        assert!(Path::arc(p(0.3, 0.0), p(0.3, 0.0), 1.0).is_err());
        let mut spec = PathSpec::line(p(0.4, 0.4), p(1.0, 0.0), 0.1, Elbow::Up);
        spec.center_m = Some([0.0, 0.0]);
        assert_eq!(spec.build().unwrap_err().to_string(), "a line path does not take `center_m`");
        spec.center_m = None;
        spec.length_m = None;
        assert_eq!(spec.build().unwrap_err().to_string(), "a line path needs `length_m`");
        let many: Vec<Cartesian> = (0..40).map(|i| p(i as f64 * 0.01, (i % 2) as f64 * 0.01)).collect();
        assert!(matches!(Path::polyline(&many, 0.001), Err(PathError::TooManySegments(_))));
    }

    #[test]
    fn an_arc_takes_one_turn_to_rounding_alone_or_in_a_chain() {
        // A full circle computed from its end points may come out a few ulps over 2π.
        let full = 2.0 * PI * (1.0 + 4.0 * f64::EPSILON);
        let (start, center) = (p(0.5, 0.0), p(0.3, 0.0));
        let segment = |sweep_rad| Segment::Arc { center, radius_m: 0.2, start_angle_rad: 0.0, sweep_rad };
        for sweep in [full, -full] {
            assert!(Path::arc(start, center, sweep).is_ok());
            assert!(Path::blended(&[segment(sweep)], 1e-3).is_ok());
        }
        for sweep in [2.0 * PI + 1e-9, f64::NAN, 0.0] {
            let alone = Path::arc(start, center, sweep).unwrap_err();
            assert!(matches!(alone, PathError::NotPositive { .. }), "{sweep}: {alone:?}");
            assert_eq!(Path::blended(&[segment(sweep)], 1e-3).unwrap_err().to_string(), alone.to_string(), "{sweep}");
        }
    }

    #[test]
    fn spec_from_toml_builds_an_arc() {
        let spec: PathSpec = toml::from_str(
            "kind = \"arc\"\nelbow = \"up\"\nstart_m = [0.5, 0.0]\ncenter_m = [0.3, 0.0]\nsweep_deg = 90.0",
        )
        .unwrap();
        let path = spec.build().unwrap();
        assert!((path.length_m() - 0.1 * PI).abs() < 1e-12);
        let e = toml::from_str::<PathSpec>("kind = \"spiral\"\nelbow = \"up\"").unwrap_err().to_string();
        assert!(e.contains("spiral"), "{e}");
    }

    proptest! {
        /// The nearest point found is no farther than any sampled point of the path, and a
        /// point on the path is found at its own arc length.
        #[test]
        fn nearest_point_beats_dense_sampling(
            x in -0.2f64..0.8, y in -0.5f64..0.5, sweep in -6.0f64..6.0, s_frac in 0.0f64..1.0,
        ) {
            prop_assume!(sweep.abs() > 0.05);
            for path in [
                Path::arc(p(0.5, 0.0), p(0.3, 0.1), sweep).unwrap(),
                Path::polyline(&[p(0.3, 0.3), p(0.6, 0.3), p(0.6, 0.0), p(0.3, -0.2)], 0.02).unwrap(),
            ] {
                let q = p(x, y);
                let d = path.distance(&q);
                for k in 0..=2000 {
                    let on = path.at(path.length_m() * k as f64 / 2000.0).position;
                    prop_assert!(d <= (on - q).norm() + 1e-12);
                }
                let s = s_frac * path.length_m();
                prop_assert!(path.distance(&path.at(s).position) < 1e-9);
            }
        }
    }
}
