//! The paper's simulation study on paper-line (DESIGN.md §2), checked against the
//! acceptance criteria of the control-core issue and the known weak points of DESIGN.md §1.

use scarad_config::Scenario;
use scarad_control::Mode;
use scarad_record::Run;
use std::path::Path;
use vcan_sim::offline::run;

fn scenario() -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line.toml")).unwrap()
}

/// The paper's three controllers.
fn runs(s: &Scenario) -> [Run; 3] {
    [Mode::Pd, Mode::PdDob, Mode::Proposed].map(|m| run(s, m))
}

/// Largest deviation before the modified reference starts to decelerate at the end of the
/// move: the first sample past the nominal profile's deceleration start where |ṗ_m| drops.
fn max_dev_before_final_deceleration(run: &Run, decel_start_s: f64) -> f64 {
    let end = run
        .records
        .windows(2)
        .position(|w| w[1].t_s >= decel_start_s && w[1].modified_speed_m_s < w[0].modified_speed_m_s)
        .expect("the modified reference decelerates");
    run.records[..=end].iter().map(|r| r.deviation_mm).fold(0.0, f64::max)
}

fn decel_start_s(s: &Scenario) -> f64 {
    let p = s.plan(Mode::Proposed).route.profile;
    p.duration_s() - s.profile.speed_m_s / s.profile.accel_m_s2
}

#[test]
fn start_acceleration_is_the_admissible_one() {
    let s = scenario();
    let a = run(&s, Mode::Proposed).start_accel_max.expect("the start saturates joint 1");
    let expected = [4.95, -22.0];
    for (got, want) in [a.x, a.y].into_iter().zip(expected) {
        assert!(((got - want) / want).abs() < 0.02, "start_accel_max {a} vs {expected:?}");
    }
}

fn check_the_paper_study(s: &Scenario) {
    let [pd, pd_dob, proposed] = runs(s);
    assert!(pd.metrics.max_dev_mm > 10.0, "pd: {:?}", pd.metrics);
    assert!(pd_dob.metrics.max_dev_mm > 10.0, "pd-dob: {:?}", pd_dob.metrics);
    let before = max_dev_before_final_deceleration(&proposed, decel_start_s(s));
    assert!(before < 1.0, "proposed leaves the line by {before} mm before decelerating");
    assert!(
        proposed.metrics.max_dev_mm < pd_dob.metrics.max_dev_mm / 10.0,
        "proposed {} mm vs pd-dob {} mm",
        proposed.metrics.max_dev_mm,
        pd_dob.metrics.max_dev_mm
    );
    // Joint 1 saturates at the start in every mode; the modifier keeps it off the limit
    // for much of the time the others spend there.
    for r in [&pd, &pd_dob, &proposed] {
        assert!(r.metrics.sat_s[0] > 0.01, "{}: {:?}", r.mode, r.metrics.sat_s);
    }
    assert!(proposed.metrics.sat_s[0] < 0.6 * pd_dob.metrics.sat_s[0]);
}

#[test]
fn at_the_papers_rates_only_the_modifier_keeps_to_the_line() {
    let s = scenario();
    assert_eq!((s.rates.pd_hz, s.rates.modifier_hz), (10_000.0, 1_000.0));
    check_the_paper_study(&s);
}

#[test]
fn at_the_bus_rate_only_the_modifier_keeps_to_the_line() {
    check_the_paper_study(&scenario().with_rates(Some(1_000.0), Some(1_000.0), None).unwrap());
}

#[test]
fn velocity_only_recovery_stops_short_and_position_recovery_overshoots() {
    // DESIGN.md §1's weak points of the method as printed, measured rather than hidden.
    let s = scenario();
    assert_eq!(s.controller.recovery_kp_per_s2, 0.0, "paper-line ships the paper's eq. 24");
    let paper = run(&s, Mode::Proposed).metrics;
    assert!(paper.arrival_s.is_none() && paper.end_err_mm > 10.0, "{paper:?}");
    assert!(paper.overshoot_mm < 0.1);

    let mut with_position = s.clone();
    with_position.controller.recovery_kp_per_s2 = 400.0;
    let m = run(&with_position, Mode::Proposed).metrics;
    assert!(m.arrival_s.is_some() && m.end_err_mm < 0.5, "{m:?}");
    assert!(m.overshoot_mm > 1.0, "the inadmissible final deceleration overshoots: {m:?}");
}

#[test]
fn without_saturation_every_mode_tracks_the_line() {
    // A gentle profile that no joint saturates on: all three controllers are then the same
    // PD on SERD (plus DOB), and all must follow the line closely and arrive.
    let mut s = scenario();
    s.profile.speed_m_s = 0.5;
    s.profile.accel_m_s2 = 2.0;
    s.run.duration_s = 2.5;
    let [pd, pd_dob, proposed] = runs(&s);
    for r in [&pd, &pd_dob, &proposed] {
        assert!(r.metrics.sat_s == [0.0, 0.0], "{}: {:?}", r.mode, r.metrics);
    }
    for r in [&pd_dob, &proposed] {
        assert!(r.metrics.arrival_s.is_some() && r.metrics.end_err_mm < 0.05, "{}: {:?}", r.mode, r.metrics);
        assert!(r.metrics.max_dev_mm < 0.3, "{}: {:?}", r.mode, r.metrics);
    }
    // Without the DOB, Coulomb friction against the PD's stiffness leaves a steady error:
    // f_c / (M̂ K_p) is 0.22 mrad on joint 1 and 1.2 mrad on joint 2 at K_p = 14400.
    assert!(pd.metrics.max_dev_mm < 3.0 && pd.metrics.end_err_mm > 0.3, "pd: {:?}", pd.metrics);
}
