//! The project's look-ahead time scaling against the physical limit (the time-optimal
//! traversal) on the shipped scenarios, and the paper's time-optimal feed-forward beside it.

use scarad_config::Scenario;
use scarad_control::Mode;
use std::path::Path;
use vcan_sim::offline::run;

fn scenario(name: &str) -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples").join(name)).unwrap()
}

#[test]
fn paper_line_time_optimal_traversal_is_the_independent_figure() {
    // DESIGN.md §2: about 0.460 s under the torque limits with a 2 m/s cap.
    let t = scenario("paper-line.toml").t_opt_s();
    assert!((t - 0.460).abs() < 0.01 * 0.460, "t_opt {t} s");
}

#[test]
fn lookahead_keeps_to_paper_line_and_stops_on_its_end() {
    let s = scenario("paper-line.toml");
    let r = run(&s, Mode::Lookahead);
    let m = r.metrics;
    assert!(m.max_dev_mm <= 0.5, "{m:?}");
    assert!(m.overshoot_mm <= 0.1, "{m:?}");
    assert!(m.end_err_mm <= 0.05, "{m:?}");
    let ratio = m.arrival_s.expect("arrives") / r.t_opt_s.unwrap();
    assert!(ratio <= 1.05, "arrival {ratio:.3} × t_opt");
    // The paper's method on the same file stops 74 mm short (eq. 24, velocity recovery only).
    assert!(run(&s, Mode::Proposed).metrics.arrival_s.is_none());
}

#[test]
fn lookahead_at_the_bus_rate_with_its_delay_stays_within_0_3_mm() {
    // Every rate at the 1 kHz bus cycle with the synchronous RPDO's one cycle of delay.
    let s = scenario("paper-line.toml").with_rates(Some(1_000.0), Some(1_000.0), Some(1)).unwrap();
    let m = run(&s, Mode::Lookahead).metrics;
    assert!(m.max_dev_mm <= 0.3 && m.overshoot_mm <= 0.1 && m.arrival_s.is_some(), "{m:?}");
    // With the PD's poles at -60 rad/s (the first round's tuning) the same run leaves the
    // line by more than 0.4 mm.
    let mut slow = s.clone();
    (slow.controller.kp_per_s2, slow.controller.kd_per_s) = ([3600.0; 2], [120.0; 2]);
    let m = run(&slow, Mode::Lookahead).metrics;
    assert!(m.max_dev_mm > 0.4, "{m:?}");
}

#[test]
fn lookahead_follows_the_arc_and_the_blended_polyline_without_overshoot() {
    for file in ["quarter-circle.toml", "polyline.toml"] {
        let s = scenario(file);
        let m = run(&s, Mode::Lookahead).metrics;
        assert!(m.max_dev_mm <= 1.0, "{file}: {m:?}");
        assert!(m.overshoot_mm <= 0.1 && m.end_err_mm <= 0.1 && m.arrival_s.is_some(), "{file}: {m:?}");
        // The paper's controllers leave the polyline's corners by centimetres.
        if file == "polyline.toml" {
            let pd_dob = run(&s, Mode::PdDob).metrics;
            assert!(pd_dob.max_dev_mm > 10.0, "pd-dob: {pd_dob:?}");
        }
    }
}

#[test]
fn an_unknown_payload_throws_the_time_optimal_feed_forward_off_the_line_but_not_lookahead() {
    // The paper's Fig. 11 argument: the time-optimal trajectory of the nominal model uses all
    // the torque there is, so an unmodelled 2 kg at the tip leaves nothing to correct with.
    // The look-ahead time scaling keeps to the line: its admissible s̈ comes from τ_lim − δ̂,
    // and its braking is re-planned with the tip mass it identifies on the way.
    let mut s = scenario("paper-line.toml");
    s.arm.payload_kg = 2.0;
    let topp = run(&s, Mode::Topp).metrics;
    assert!(topp.max_dev_mm > 5.0, "{topp:?}");
    let lookahead = run(&s, Mode::Lookahead).metrics;
    assert!(lookahead.max_dev_mm <= 1.0, "{lookahead:?}");
    assert!(lookahead.overshoot_mm <= 0.1 && lookahead.end_err_mm <= 0.05, "{lookahead:?}");
    // At the bus rate with its delay within 0.6 mm (0.42). Joint 2's inertia is five times
    // SERD's, and the DOB's share of its torque acts a period late: the joint rings on the
    // stop, 0.38 mm past the end.
    let bus = s.with_rates(Some(1_000.0), Some(1_000.0), Some(1)).unwrap();
    let m = run(&bus, Mode::Lookahead).metrics;
    assert!(m.max_dev_mm <= 0.6 && m.overshoot_mm <= 0.5 && m.end_err_mm <= 0.05, "{m:?}");
}

#[test]
fn lookahead_identifies_the_unknown_payload() {
    // The tip mass the controller identifies, against the truth, with and without a payload.
    for payload_kg in [0.0, 2.0] {
        let mut s = scenario("paper-line.toml");
        s.arm.payload_kg = payload_kg;
        let r = run(&s, Mode::Lookahead);
        let identified = r.identified.expect("identified on paper-line");
        assert!((identified.tip_mass_kg - payload_kg).abs() < 0.2, "{payload_kg} kg: {identified:?}");
        // The coupling stands for M₁₂ = d + b cos q₂ of DESIGN.md §2's arm (0.065 to 0.117 kg m²
        // along the line) and for what else of M − M̂ looks like it; a payload's share of M₁₂
        // belongs to the tip mass.
        assert!((0.05..0.12).contains(&identified.coupling_kgm2), "{payload_kg} kg: {identified:?}");
    }
}

#[test]
fn topp_feed_forward_with_the_nominal_model_tracks_and_is_near_optimal() {
    let s = scenario("paper-line.toml");
    let r = run(&s, Mode::Topp);
    let m = r.metrics;
    assert!(m.max_dev_mm < 2.0 && m.arrival_s.is_some(), "{m:?}");
    assert!(m.arrival_s.unwrap() / r.t_opt_s.unwrap() < 1.02, "{m:?}");
}
