//! `cargo bench -p pour-inference --bench inference` (with ORT_DYLIB_PATH set,
//! as `make bench` does): prints the cost of a model step per cell at several
//! batch sizes, window mode against streaming, and the whole engine per
//! cell-hop (decode, align, STFT, model, controller) from wire messages,
//! beside the model step at the same batch and the engine's heap
//! allocations per cell-hop in the steady state (the second half of the
//! pour; the bench's own copies of the messages are not counted).

// A counting global allocator is the one unsafe code here: it only
// forwards to the system allocator.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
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

/// The system allocator, counting allocations (ONNX Runtime's own, in
/// C++, are not seen: they are not the engine's).
struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let mut step_per_cell = BTreeMap::new();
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
        step_per_cell.insert(batch, per);
        println!(
            "| {batch} | {us:.0} | {per:.1} | {:.0} |",
            1e6 / (per * 62.5)
        );
    }
    // The service's batches are the cells whose frame fell due in a batch
    // window: their size changes from call to call.
    let sizes: Vec<usize> = (0..64).map(|i| 12 + (i * 7919) % 17).collect();
    let mut states: Vec<_> = (0..32).map(|_| m.zero_state()).collect();
    let frames: Vec<(&[f32], &[f32])> = (0..32).map(|_| (&audio[..], &ft[..])).collect();
    let mut k = 0;
    let us = time_us(400, || {
        let b = sizes[k % sizes.len()];
        k += 1;
        let mut refs: Vec<_> = states[..b].iter_mut().collect();
        m.step(&frames[..b], &mut refs).unwrap();
    });
    let mean = sizes.iter().sum::<usize>() as f64 / sizes.len() as f64;
    println!(
        "| {mean:.0}, varying 12-28 | {us:.0} | {:.1} | {:.0} |",
        us / mean,
        1e6 / (us / mean * 62.5)
    );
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
        "\n| cells | µs per cell-hop (engine: decode, align, STFT, model, controller) | model step µs per cell-step (same batch, above) | engine beyond the model, µs | heap allocations per cell-hop (steady state) | cells in real time per core |"
    );
    println!("|---|---|---|---|---|---|");
    let msgs = cell_messages(4.0);
    // POUR_BENCH_ENGINE_REPEAT=N runs the engine's rows N times over (for a
    // profiler, which then sees mostly the engine).
    let repeat: usize = std::env::var("POUR_BENCH_ENGINE_REPEAT")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(1);
    for cells in std::iter::repeat_n([1usize, 64, 256], repeat).flatten() {
        let mut engine = Engine::new(EngineConfig::default(), model());
        let ids: Vec<CellId> = (0..cells)
            .map(|i| CellId::new("bench", &format!("c{i}")).unwrap())
            .collect();
        let mut out = Vec::new();
        let hops = msgs.iter().filter(|m| matches!(m.0, Stream::Audio)).count();
        let half = msgs.len() / 2;
        let (mut steady_hops, mut copies, mut allocs_from) = (0usize, 0u64, 0u64);
        let started = Instant::now();
        for (i, (kind, bytes, t)) in msgs.iter().enumerate() {
            if i == half {
                allocs_from = ALLOCS.load(Ordering::Relaxed);
            }
            if i >= half {
                steady_hops += usize::from(matches!(kind, Stream::Audio));
                copies += ids.len() as u64;
            }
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
        let allocs = ALLOCS.load(Ordering::Relaxed) - allocs_from - copies;
        let per_hop = allocs as f64 / (steady_hops * cells) as f64;
        let step = step_per_cell.get(&cells).copied().unwrap_or(f64::NAN);
        println!(
            "| {cells} | {us:.1} | {step:.1} | {:.1} | {per_hop:.1} | {:.0} |",
            us - step,
            1e6 / (us * 62.5)
        );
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
