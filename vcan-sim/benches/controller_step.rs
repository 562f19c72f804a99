//! One controller step in each mode at the paper's rates (PD/DOB 10 kHz, modifier 1 kHz),
//! fed with the encoder readings of a closed-loop paper-line run on the simulated arm, so that
//! the step sees the saturated start, the cruise and the end in their real proportions.

use criterion::{criterion_group, criterion_main, Criterion};
use scarad_control::controller::{Controller, Mode};
use scarad_control::motion::Motion;
use scarad_control::JointVector;
use std::hint::black_box;
use std::path::Path;
use vcan_sim::offline::NOISE_SEED;
use vcan_sim::plant::Plant;
use vcan_sim::scenario::Scenario;

/// A controller ready to start paper-line and the measurements a closed loop gave it.
fn closed_loop(scenario: &Scenario, mode: Mode) -> (Controller, Vec<JointVector<2>>) {
    let mut plant = Plant::new(
        scenario.arm_model(),
        JointVector::<2>::from(scenario.arm.amplifier_limit_nm),
        scenario.encoder.encoder(NOISE_SEED),
        scenario.rates.plant_substep_s,
        scenario.start_configuration(),
    );
    let mut initial = Controller::new(scenario.controller_config(mode), plant.measured_position()).unwrap();
    initial.start(Motion::Path(scenario.plan(mode)));
    let mut controller = initial.clone();
    let period = 1.0 / scenario.rates.pd_hz;
    let steps = (scenario.run.duration_s * scenario.rates.pd_hz) as usize;
    let mut measurements = Vec::with_capacity(steps);
    for _ in 0..steps {
        let q = plant.measured_position();
        measurements.push(q);
        let out = controller.step(&q);
        plant.advance(&out.torque_nm, period);
    }
    (initial, measurements)
}

fn bench(c: &mut Criterion) {
    let scenario = Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line.toml")).unwrap();
    let mut group = c.benchmark_group("controller_step");
    for mode in Mode::ALL {
        let (initial, measurements) = closed_loop(&scenario, mode);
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

criterion_group!(benches, bench);
criterion_main!(benches);
