//! Encoding and decoding the cycle's PDOs (DESIGN.md §4): the master decodes two TPDO1 and
//! encodes two RPDO1 per cycle; the drives do the opposite.

use criterion::{criterion_group, criterion_main, Criterion};
use scarad_drivers::canopen::pdo::{Rpdo1, Tpdo1};
use scarad_drivers::canopen::NodeId;
use std::hint::black_box;

fn pdo(c: &mut Criterion) {
    let node = NodeId::new(1).unwrap();
    let tpdo = Tpdo1 { statusword: 0x1237, position: -123_456, torque: -850 };
    let rpdo = Rpdo1 { controlword: 0x000F, target_torque: 1234, digital_outputs: None };
    let (tpdo_frame, rpdo_frame) = (tpdo.encode(node), rpdo.encode(node));
    let mut group = c.benchmark_group("pdo");
    group.bench_function("tpdo1_encode", |b| b.iter(|| black_box(black_box(tpdo).encode(black_box(node)))));
    group.bench_function("tpdo1_decode", |b| b.iter(|| black_box(Tpdo1::decode(black_box(&tpdo_frame)))));
    group.bench_function("rpdo1_encode", |b| b.iter(|| black_box(black_box(rpdo).encode(black_box(node)))));
    group.bench_function("rpdo1_decode", |b| b.iter(|| black_box(Rpdo1::decode(black_box(&rpdo_frame)))));
    group.finish();
}

criterion_group!(benches, pdo);
criterion_main!(benches);
