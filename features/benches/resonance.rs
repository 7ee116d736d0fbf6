//! Cost of the resonance tracker per hop (16 ms of one stream).
//!
//! `cargo bench -p pour-features --bench resonance`; one iteration is one
//! hop, so the time is the cost per hop and per stream (the inference
//! service runs one tracker per cell).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pour_features::contract::HOP;
use pour_features::resonance::{ResonanceConfig, ResonancePlan, ResonanceTracker};

/// One second of a resonance near 700 Hz with its 3rd and 5th modes, in noise.
fn pour_like(n: usize) -> Vec<f32> {
    let mut x = 0x1234_5678u32;
    let mut noise = move || {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        x as f32 / u32::MAX as f32 - 0.5
    };
    (0..n)
        .map(|i| {
            let t = i as f32 / 16_000.0;
            let tone: f32 = [(700.0, 0.3), (2100.0, 0.15), (3500.0, 0.1)]
                .iter()
                .map(|&(f, a)| a * (std::f32::consts::TAU * f * t).sin())
                .sum();
            tone * (1.0 + noise()) + 0.1 * noise()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("resonance tracker");
    g.throughput(Throughput::Elements(1));
    let audio = pour_like(16_000);
    let plan = ResonancePlan::new(ResonanceConfig::default());
    let mut tracker = ResonanceTracker::new(&plan);
    let mut hops = audio.chunks_exact(HOP).cycle();
    g.bench_function("one hop, default (64 ms window, 2048-point FFT)", |b| {
        b.iter(|| tracker.push_hop(hops.next().unwrap()))
    });
    let mut config = ResonanceConfig::default();
    config.spectrum.fft_len = 1024;
    let mut tracker = ResonanceTracker::new(&ResonancePlan::new(config));
    g.bench_function("one hop, no zero padding (1024-point FFT)", |b| {
        b.iter(|| tracker.push_hop(hops.next().unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
