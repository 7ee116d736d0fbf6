//! How much faster than real time one simulated cell runs on one core.
//!
//! `cargo bench -p pour-sim --bench cell`; one iteration is one simulated
//! second, so the reported throughput (elem/s) is the real-time factor.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pour_sim::wire::WireEncoder;
use pour_sim::{Cell, Container, NoiseConfig, NoiseKind, RobotCommand, Scenario, StepOutput};

/// A cell 15 s into a pour into container 1, when every part is busy.
fn pouring_cell(noise: bool) -> Cell {
    let mut s = Scenario::new(Container::builtin(1).unwrap(), 7);
    if noise {
        s.noise = Some(NoiseConfig {
            kind: NoiseKind::Pr2,
            snr_db: 5.0,
            speaker_distances_m: vec![1.0],
        });
    }
    let mut cell = Cell::new(s).unwrap();
    cell.command(RobotCommand::Start);
    let mut out = StepOutput::default();
    cell.step(15.0, &mut out);
    cell
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("one simulated second");
    group.throughput(Throughput::Elements(1));
    group.sample_size(20);
    for (name, noise) in [("clean", false), ("pr2 noise 5 dB", true)] {
        let cell = pouring_cell(noise);
        let mut out = StepOutput::default();
        group.bench_function(format!("cell step, {name}"), |b| {
            b.iter_batched_ref(
                || cell.clone(),
                |cell| {
                    for _ in 0..64 {
                        cell.step(1.0 / 64.0, &mut out);
                    }
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
    let cell = pouring_cell(false);
    group.bench_function("cell step + 16 kHz wire encoding", |b| {
        b.iter_batched_ref(
            || {
                (
                    cell.clone(),
                    WireEncoder::new(44_100, 0).unwrap(),
                    StepOutput::default(),
                )
            },
            |(cell, enc, out)| {
                let mut frames = 0;
                for _ in 0..64 {
                    cell.step(1.0 / 64.0, out);
                    enc.encode(out, |_| frames += 1).unwrap();
                }
                frames
            },
            criterion::BatchSize::LargeInput,
        )
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
