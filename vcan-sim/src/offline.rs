//! Offline experiments: a controller on the simulated arm with no bus in between, one PD
//! period at a time, measured on the true plant state.

use crate::plant::{Encoder, Plant, Realism};
use scarad_config::Scenario;
use scarad_control::{Controller, JointVector, Mode, Modification, Motion, REPLAN_LATENCY_S};
use scarad_record::{Record, Run};

/// The encoder noise's seed: every run of a scenario sees the same noise, so controllers and
/// sweep points compare on equal terms.
pub const NOISE_SEED: u64 = 0;

fn pair(v: &JointVector<2>) -> [f64; 2] {
    [v[0], v[1]]
}

/// Runs `mode` through `scenario` from rest at the path's start, with the noise of
/// [`NOISE_SEED`].
pub fn run(scenario: &Scenario, mode: Mode) -> Run {
    run_seeded(scenario, mode, NOISE_SEED)
}

/// [`run`] with the encoder's read noise and latch jitter drawn from the stream `seed` selects:
/// where a scenario has either, one realisation of it among others.
pub fn run_seeded(scenario: &Scenario, mode: Mode, seed: u64) -> Run {
    let model = scenario.arm_model();
    let kin = model.kinematics();
    let motion = scenario.plan(mode);
    let path = motion.route.path;
    let limit = JointVector::<2>::from(scenario.arm.amplifier_limit_nm);
    let mut plant = Plant::new(
        model,
        limit,
        Encoder::of(&scenario.encoder, seed),
        scenario.rates.plant_substep_s,
        scenario.start_configuration(),
    )
    .with_realism(Realism::of(&scenario.arm, &scenario.amplifier));
    let config = scenario.controller_config(mode);
    let mut controller = Controller::new(config, plant.measured_position()).expect("scenario validated when loaded");
    controller.start(Motion::Path(motion));

    let period = 1.0 / scenario.rates.pd_hz;
    let steps = (scenario.run.duration_s * scenario.rates.pd_hz).round() as usize;
    let mut records = Vec::with_capacity(steps);
    let mut start_accel_max = None;
    let mut in_flight = JointVector::<2>::zeros();
    let mut replan = None;
    let mut identified = None;
    for k in 0..steps {
        let t_s = k as f64 * period;
        let truth = *plant.state();
        let reading = plant.measured_position();
        let out = controller.step(&reading);
        identified = out.serd_correction.map(|e| e.correction).or(identified);
        if let Some(request) = controller.take_braking_replan() {
            replan = Some((t_s + REPLAN_LATENCY_S, request.plan(&config)));
        }
        if let Some((_, braking)) = replan.filter(|(due, _)| t_s >= *due) {
            controller.install_braking(&braking);
            replan = None;
        }
        if let (None, Modification::Scaled { .. }) = (start_accel_max, out.modification) {
            start_accel_max = Some(out.modified.acceleration);
        }
        // A synchronous RPDO is applied at the next SYNC: the plant sees the command late.
        let command = if scenario.rates.actuation_delay_cycles == 0 { out.torque_nm } else { in_flight };
        in_flight = out.torque_nm;
        let applied = plant.advance(&command, period);
        let tip = kin.forward(&truth.position);
        records.push(Record {
            t_s,
            q_rad: pair(&truth.position),
            qd_rad_s: pair(&truth.velocity),
            q_encoder_rad: pair(&reading),
            q_estimated_rad: pair(&out.position_rad),
            qd_estimated_rad_s: pair(&out.velocity_rad_s),
            holding: out.holding,
            tau_cmd_nm: pair(&out.torque_nm),
            tau_applied_nm: pair(&applied),
            disturbance_nm: pair(&out.disturbance_nm),
            tip_m: pair(&tip),
            tip_velocity_m_s: pair(&(kin.jacobian(&truth.position) * truth.velocity)),
            reference_m: pair(&out.reference.position),
            reference_speed_m_s: out.reference.velocity.norm(),
            modified_m: pair(&out.modified.position),
            modified_speed_m_s: out.modified.velocity.norm(),
            deviation_mm: path.distance(&tip) * 1e3,
            along_m: path.nearest(&tip),
            alpha: out.modification.alpha(),
            saturated: out.modification.is_saturated(),
            at_limit: out.at_limit,
        });
    }
    Run {
        start_accel_max: if mode == Mode::Proposed { start_accel_max } else { None },
        t_opt_s: Some(scenario.t_opt_s()),
        identified,
        ..Run::measured(mode, records, &path, period)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn example(name: &str) -> String {
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples").join(name)).unwrap()
    }

    fn short(text: &str) -> Scenario {
        let text = text.replace("duration_s = 1.0", "duration_s = 0.03");
        Scenario::parse(&text, Path::new("test.toml")).unwrap()
    }

    #[test]
    fn with_every_realism_option_explicitly_off_a_run_is_the_default_run() {
        let explicit = example("paper-line.toml");
        assert!(explicit.contains("latch_jitter_us = 0.0") && explicit.contains("[amplifier]"));
        // The same file without the new keys: everything at its default.
        let new_keys = [
            "ripple_nm",
            "ripple_periods_per_rev",
            "stiction_nm",
            "stribeck_velocity_rad_s",
            "noise_counts",
            "latch_jitter_us",
            "current_bandwidth_hz",
            "torque_quantum_permille",
            "[amplifier]",
        ];
        let default: String =
            explicit.lines().filter(|l| !new_keys.iter().any(|k| l.starts_with(k))).map(|l| format!("{l}\n")).collect();
        assert!(!default.contains("latch_jitter_us"));
        for mode in [Mode::Pd, Mode::Proposed] {
            let (a, b) = (run(&short(&explicit), mode), run(&short(&default), mode));
            assert_eq!(a.records.len(), 300);
            assert_eq!(a.records, b.records, "{mode}");
        }
    }

    #[test]
    fn the_real_plant_moves_the_run_and_repeats_it() {
        let real = example("paper-line-real.toml");
        let (a, b) = (run(&short(&real), Mode::Pd), run(&short(&real), Mode::Pd));
        assert_eq!(a.records, b.records, "seeded: the same run twice");
        // Off, at the same rates, the records differ: the options do something.
        let off = ["latch_jitter_us", "current_bandwidth_hz", "torque_quantum_permille", "noise_counts"].iter().fold(
            real.clone(),
            |t, k| {
                t.lines().map(|l| if l.starts_with(k) { format!("{k} = 0.0\n") } else { format!("{l}\n") }).collect()
            },
        );
        let ideal = run(&short(&off), Mode::Pd);
        assert_ne!(a.records, ideal.records);
    }
}
