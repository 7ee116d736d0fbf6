//! `cargo bench -p pour-inference --bench inference` (with ORT_DYLIB_PATH set,
//! as `make bench` does): prints the cost of a model step per cell at several
//! batch sizes, window mode against streaming, and the whole engine per
//! cell-hop (decode, align, STFT, model, controller) from wire messages.

use std::path::PathBuf;
use std::time::Instant;

use pour_features::contract::{AUDIO_BINS, FT_VALUES};
use pour_inference::cell::WINDOW_FRAMES;
use pour_inference::engine::{Engine, EngineConfig, Inbound};
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::wire::{WireEncoder, WireMessage};
use prost::Message;

fn model() -> OnnxModel {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    OnnxModel::load(&path).expect("models/mpnet.onnx and ORT_DYLIB_PATH")
}

/// Median of `runs` timings of `f`, in µs.
fn time_us(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let mut m = model();
    println!(
        "| batch (cells) | µs per call | µs per cell-step | cells in real time per core (62.5 steps/s) |"
    );
    println!("|---|---|---|---|");
    let audio = vec![0.1f32; AUDIO_BINS];
    let ft = [0.1f32; FT_VALUES];
    let mut streaming_1 = 0.0;
    for batch in [1usize, 16, 64, 256] {
        let frames: Vec<(&[f32], &[f32])> = (0..batch).map(|_| (&audio[..], &ft[..])).collect();
        let mut states: Vec<_> = (0..batch).map(|_| m.zero_state()).collect();
        let us = time_us(if batch > 64 { 30 } else { 200 }, || {
            let mut refs: Vec<_> = states.iter_mut().collect();
            m.step(&frames, &mut refs).unwrap();
        });
        if batch == 1 {
            streaming_1 = us;
        }
        let per = us / batch as f64;
        println!(
            "| {batch} | {us:.0} | {per:.1} | {:.0} |",
            1e6 / (per * 62.5)
        );
    }
    let wa = vec![0.1f32; WINDOW_FRAMES * AUDIO_BINS];
    let wf = vec![0.1f32; WINDOW_FRAMES * FT_VALUES];
    let window = time_us(30, || {
        m.window(&wa, &wf, WINDOW_FRAMES).unwrap();
    });
    println!(
        "\nwindow mode: {window:.0} µs per 4 s window; at 12.5 Hz that is {:.0} µs per cell per hop, \
         {:.1}x the streaming step at batch 1 ({streaming_1:.0} µs)",
        window / 5.0,
        window / 5.0 / streaming_1
    );

    // The whole engine from wire messages: N simulated cells, 4 s each.
    println!(
        "\n| cells | µs per cell-hop (engine: decode, align, STFT, model, controller) | cells in real time per core |"
    );
    println!("|---|---|---|");
    let msgs = cell_messages(4.0);
    for cells in [1usize, 64, 256] {
        let mut engine = Engine::new(EngineConfig::default(), model());
        let ids: Vec<CellId> = (0..cells)
            .map(|i| CellId::new("bench", &format!("c{i}")).unwrap())
            .collect();
        let mut out = Vec::new();
        let hops = msgs.iter().filter(|m| matches!(m.0, Stream::Audio)).count();
        let started = Instant::now();
        for (kind, bytes, t) in &msgs {
            for id in &ids {
                let msg = match kind {
                    Stream::Audio => Inbound::Audio(bytes.clone()),
                    Stream::Ft => Inbound::Ft(bytes.clone()),
                };
                engine.handle(id, msg, *t, &mut out);
            }
            if matches!(kind, Stream::Ft) {
                engine.run_due(*t, &mut out).unwrap();
                engine.tick(*t, &mut out);
                out.clear();
            }
        }
        let us = started.elapsed().as_secs_f64() * 1e6 / (hops * cells) as f64;
        println!("| {cells} | {us:.1} | {:.0} |", 1e6 / (us * 62.5));
    }
}

#[derive(Clone, Copy)]
enum Stream {
    Audio,
    Ft,
}

/// Encoded audio and F/T messages of one simulated pour, with a plausible
/// arrival time each.
fn cell_messages(seconds: f64) -> Vec<(Stream, Vec<u8>, i64)> {
    let t0 = 1_700_000_000_000_000_000;
    let scenario = Scenario::new(Container::builtin(1).unwrap(), 3);
    let mic = scenario.mic_rate_hz;
    let mut cell = Cell::new(scenario).unwrap();
    let mut enc = WireEncoder::new(mic, t0).unwrap();
    let mut out = StepOutput::default();
    let mut msgs = Vec::new();
    while cell.time_s() < seconds {
        cell.step(0.001, &mut out);
        enc.encode(&out, |m| match m {
            WireMessage::Audio(a) => msgs.push((
                Stream::Audio,
                a.encode_to_vec(),
                a.first_sample_time_ns + 20_000_000,
            )),
            WireMessage::Ft(f) => msgs.push((
                Stream::Ft,
                f.encode_to_vec(),
                f.first_sample_time_ns + 20_000_000,
            )),
            _ => {}
        })
        .unwrap();
    }
    msgs
}
