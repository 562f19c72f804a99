//! The two steps of a simulation: one controller step in each mode at the paper's rates
//! (PD/DOB 10 kHz, modifier 1 kHz), fed with the encoder readings of a closed-loop paper-line
//! run on the simulated arm, so that the step sees the saturated start, the cruise and the end
//! in their real proportions; and the plant's step (RK4 at 10 µs sub-steps) over one PD period
//! and over one 1 kHz bus cycle, fed with that run's torques from its states.

use criterion::{criterion_group, criterion_main, Criterion};
use scarad_config::Scenario;
use scarad_control::{Controller, JointVector, Mode, Motion};
use std::hint::black_box;
use std::path::Path;
use vcan_sim::offline::NOISE_SEED;
use vcan_sim::plant::{Encoder, Plant};

/// A closed-loop paper-line run: the controller ready to start it, the plant at its start,
/// and per PD step the measurement the controller got and the torque it commanded.
struct ClosedLoop {
    controller: Controller,
    plant: Plant,
    measurements: Vec<JointVector<2>>,
    torques: Vec<JointVector<2>>,
}

fn closed_loop(scenario: &Scenario, mode: Mode) -> ClosedLoop {
    let mut plant = Plant::new(
        scenario.arm_model(),
        JointVector::<2>::from(scenario.arm.amplifier_limit_nm),
        Encoder::of(&scenario.encoder, NOISE_SEED),
        scenario.rates.plant_substep_s,
        scenario.start_configuration(),
    );
    let mut initial = Controller::new(scenario.controller_config(mode), plant.measured_position()).unwrap();
    initial.start(Motion::Path(scenario.plan(mode)));
    let mut controller = initial.clone();
    let start = plant.clone();
    let period = 1.0 / scenario.rates.pd_hz;
    let steps = (scenario.run.duration_s * scenario.rates.pd_hz) as usize;
    let mut measurements = Vec::with_capacity(steps);
    let mut torques = Vec::with_capacity(steps);
    for _ in 0..steps {
        let q = plant.measured_position();
        measurements.push(q);
        let out = controller.step(&q);
        torques.push(out.torque_nm);
        plant.advance(&out.torque_nm, period);
    }
    ClosedLoop { controller: initial, plant: start, measurements, torques }
}

fn scenario() -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line.toml")).unwrap()
}

fn controller_step(c: &mut Criterion) {
    let scenario = scenario();
    let mut group = c.benchmark_group("controller_step");
    for mode in Mode::ALL {
        let ClosedLoop { controller: initial, measurements, .. } = closed_loop(&scenario, mode);
        let mut controller = initial.clone();
        let mut next = 0;
        group.bench_function(mode.name(), |b| {
            b.iter(|| {
                if next == measurements.len() {
                    // Once per simulated second: start the move again.
                    controller = initial.clone();
                    next = 0;
                }
                let out = controller.step(black_box(&measurements[next]));
                next += 1;
                black_box(out)
            })
        });
    }
    group.finish();
}

fn plant_step(c: &mut Criterion) {
    let scenario = scenario();
    let run = closed_loop(&scenario, Mode::Lookahead);
    let pd_period_s = 1.0 / scenario.rates.pd_hz;
    let mut group = c.benchmark_group("plant_step");
    for (name, dt_s) in [("pd_period", pd_period_s), ("bus_cycle_1ms", 1e-3)] {
        let mut plant = run.plant.clone();
        let mut next = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                if next == run.torques.len() {
                    plant = run.plant.clone();
                    next = 0;
                }
                let applied = plant.advance(black_box(&run.torques[next]), dt_s);
                // Keep the plant on the run's trajectory: the torques are the run's per PD period.
                next += ((dt_s / pd_period_s).round() as usize).max(1).min(run.torques.len() - next);
                black_box(applied)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, controller_step, plant_step);
criterion_main!(benches);
