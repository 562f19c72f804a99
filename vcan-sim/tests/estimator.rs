//! The joint-state estimator on paper-line (`lookahead`, measured on the true plant): what the
//! sensing issue asks of it, on the ideal plant, with encoder noise that nothing is retuned for,
//! holding after arrival, and on the plant as real as the bench.

use scarad_config::Scenario;
use scarad_control::Mode;
use scarad_record::Run;
use std::path::Path;
use vcan_sim::offline::run;

/// A 2^20-count encoder's quantum (rad).
const COUNT: f64 = std::f64::consts::TAU / 1_048_576.0;

fn scenario(name: &str) -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples").join(name)).unwrap()
}

/// paper-line with encoder read noise of `noise_counts` (σ), run long enough to hold 0.6 s
/// after arriving.
fn paper_line(noise_counts: f64) -> Scenario {
    let mut s = scenario("paper-line.toml");
    s.encoder.noise_counts = noise_counts;
    s.run.duration_s = 1.2;
    s
}

/// The standard deviation of joint 1's commanded torque from one sample to the next while the
/// arm cruises (0.15–0.4 s), N m.
fn torque_chatter(run: &Run) -> f64 {
    let steps: Vec<f64> = run
        .records
        .windows(2)
        .filter(|w| (0.15..=0.4).contains(&w[1].t_s))
        .map(|w| w[1].tau_cmd_nm[0] - w[0].tau_cmd_nm[0])
        .collect();
    std_dev(&steps)
}

fn std_dev(values: &[f64]) -> f64 {
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt()
}

/// Holding 0.2–0.6 s after arrival: each joint's largest distance from where it settled (its
/// mean over the window, counts) and joint 1's torque standard deviation (N m).
fn holding(run: &Run) -> ([f64; 2], f64) {
    let arrival = run.metrics.arrival_s.expect("arrives");
    let window: Vec<_> = run.records.iter().filter(|r| (arrival + 0.2..=arrival + 0.6).contains(&r.t_s)).collect();
    assert!(window.len() > 3000, "the run holds 0.6 s after arriving");
    let spread = [0, 1].map(|j| {
        let q: Vec<f64> = window.iter().map(|r| r.q_rad[j]).collect();
        let settled = q.iter().sum::<f64>() / q.len() as f64;
        q.iter().map(|v| (v - settled).abs()).fold(0.0, f64::max) / COUNT
    });
    let torque: Vec<f64> = window.iter().map(|r| r.tau_cmd_nm[0]).collect();
    (spread, std_dev(&torque))
}

#[test]
fn on_the_ideal_plant_paper_line_keeps_within_0_2_mm_without_torque_chatter() {
    let s = paper_line(0.0);
    let r = run(&s, Mode::Lookahead);
    let m = &r.metrics;
    let ratio = m.arrival_s.expect("arrives") / r.t_opt_s.unwrap();
    assert!(m.max_dev_mm <= 0.2 && m.overshoot_mm <= 0.05 && ratio <= 1.02, "{m:?}, {ratio:.4} × t_opt");
    let chatter = torque_chatter(&r);
    assert!(chatter <= 1.0, "joint 1's torque moves by {chatter:.2} N m a sample");
    // The encoder difference through a low-pass, as the servo sensed before the estimator,
    // turns the 0.06 rad/s velocity quantum into torque steps of several N m.
    let mut low_pass = s.clone();
    low_pass.controller.velocity_filter_rad_s = Some([2000.0, 2000.0]);
    let before = torque_chatter(&run(&low_pass, Mode::Lookahead));
    assert!(before > 4.0 * chatter, "low-pass {before:.2} N m, estimator {chatter:.2} N m");
}

#[test]
fn encoder_noise_of_2_and_5_counts_is_met_without_retuning() {
    for (noise, bound_mm) in [(2.0, 0.3), (5.0, 0.6)] {
        let r = run(&paper_line(noise), Mode::Lookahead);
        assert!(r.metrics.max_dev_mm <= bound_mm && r.metrics.arrival_s.is_some(), "σ = {noise}: {:?}", r.metrics);
    }
    // Without the adaptation of the bandwidths to the measured noise, 5 counts throw the arm
    // off by more than a millimetre.
    let mut fixed = paper_line(5.0);
    fixed.controller.estimator_reference_noise_counts = Some(1e3);
    let m = run(&fixed, Mode::Lookahead).metrics;
    assert!(m.max_dev_mm > 1.0, "{m:?}");
}

#[test]
fn holding_after_arrival_neither_hunts_nor_chatters() {
    for noise in [0.0, 1.0] {
        let r = run(&paper_line(noise), Mode::Lookahead);
        let (spread, torque_std) = holding(&r);
        assert!(spread.iter().all(|&c| c <= 3.0), "σ = {noise}: {spread:?} counts from where it settled");
        assert!(torque_std <= 0.3, "σ = {noise}: joint 1's torque std {torque_std:.3} N m");
        // Both joints hold: the DOB's estimate held, the estimator at its holding bandwidth.
        let last = r.records.last().unwrap();
        assert_eq!(last.holding, [true, true], "σ = {noise}");
    }
}

#[test]
fn the_estimated_state_is_recorded_beside_the_reading_and_follows_the_truth() {
    let r = run(&paper_line(0.0), Mode::Lookahead);
    for rec in r.records.iter().skip(100) {
        for j in 0..2 {
            assert!((rec.q_encoder_rad[j] - rec.q_rad[j]).abs() <= COUNT, "{rec:?}");
            assert!((rec.q_estimated_rad[j] - rec.q_rad[j]).abs() <= 3.0 * COUNT, "t = {}: joint {}", rec.t_s, j + 1);
            assert!((rec.qd_estimated_rad_s[j] - rec.qd_rad_s[j]).abs() <= 0.02, "t = {}: joint {}", rec.t_s, j + 1);
        }
    }
}

#[test]
fn the_plant_as_real_as_the_bench_at_the_bus_rate_keeps_within_0_5_mm_and_stops_on_the_end() {
    // On every realisation of its read noise and latch jitter, not only on the one the offline
    // runs use.
    let s = scenario("paper-line-real.toml");
    assert_eq!((s.rates.pd_hz, s.rates.actuation_delay_cycles), (1000.0, 1));
    for seed in 0..8 {
        let r = vcan_sim::offline::run_seeded(&s, Mode::Lookahead, seed);
        let m = &r.metrics;
        let ratio = m.arrival_s.expect("arrives") / r.t_opt_s.unwrap();
        assert!(
            m.max_dev_mm <= 0.5 && ratio <= 1.03 && m.overshoot_mm <= 0.1,
            "seed {seed}: {m:?}, {ratio:.4} × t_opt"
        );
    }
}
