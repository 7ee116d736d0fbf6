//! Feature extraction speed for one stream on one core.
//!
//! `cargo bench -p pour-features --bench features`; one iteration is one
//! second of signal, so the throughput (elem/s) is the real-time factor.

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use pour_features::contract::Normalization;
use pour_features::frames::{AudioFeaturizer, ft_block};
use pour_features::resample::StreamingResampler;
use pour_features::resonance::{ResonancePlan, ResonanceTracker};

fn noise(n: usize) -> Vec<f32> {
    let mut x = 0x1234_5678u32;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x as f32 / u32::MAX as f32 - 0.5) * 0.2
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("one second of one stream");
    g.throughput(Throughput::Elements(1));
    let audio = noise(16_000);
    g.bench_function("audio frames: STFT + dB + normalise (62 hops)", |b| {
        b.iter_batched_ref(
            || AudioFeaturizer::new(Normalization::PAPER),
            |f| {
                let mut n = 0;
                for hop in audio.chunks(256) {
                    f.push(hop, |_| n += 1);
                }
                n
            },
            BatchSize::SmallInput,
        )
    });
    // The tracker's cost per frame does not depend much on what it hears:
    // a resonance in noise stands for a pour.
    let pour: Vec<f32> = audio
        .iter()
        .enumerate()
        .map(|(i, &n)| n + 0.3 * (i as f32 * 2.0 * std::f32::consts::PI * 900.0 / 16_000.0).sin())
        .collect();
    g.bench_function("resonance tracker (62 frames)", |b| {
        b.iter_batched_ref(
            || ResonanceTracker::new(ResonancePlan::standard()),
            |t| {
                let mut n = 0;
                for hop in pour.chunks(256) {
                    t.push(hop, |_| n += 1);
                }
                n
            },
            BatchSize::SmallInput,
        )
    });
    let ft = [[1.0f32; 6]; 8];
    g.bench_function("F/T blocks (62 x 8 samples)", |b| {
        b.iter(|| {
            (0..62)
                .map(|_| ft_block(&ft, &Normalization::PAPER)[47])
                .sum::<f32>()
        })
    });
    let native = noise(44_100);
    g.bench_function("resample 44.1 kHz -> 16 kHz", |b| {
        b.iter_batched_ref(
            || StreamingResampler::new(44_100, 16_000).unwrap(),
            |r| {
                let mut n = 0;
                for chunk in native.chunks(441) {
                    r.push(chunk, |o| n += o.len()).unwrap();
                }
                n
            },
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
