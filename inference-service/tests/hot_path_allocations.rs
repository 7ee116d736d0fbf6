//! The engine's hot path allocates nothing per cell-hop once warm: six
//! cells' wire messages in (audio and F/T, as a worker gets them), one
//! batched ONNX step per hop, estimates out. A counting allocator tells
//! the engine's own allocations from those made inside the model call
//! (ONNX Runtime's Rust wrapper makes a few per call, whatever the batch
//! size), over the second half of 4 s of pouring, after the first half
//! warmed every buffer up.
//!
//! What the engine may still allocate in that half, and nothing else: the
//! container id a status carries (statuses go out at 2 Hz per cell, and
//! the three cells told their container have one), one per status.

// A counting global allocator is the one unsafe code here: it only
// forwards to the system allocator.
#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell as ThreadFlag;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use pour_features::contract::Normalization;
use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::model::{LstmState, Model, StepBatch};
use pour_inference::runner::{ModelError, OnnxModel};
use pour_proto::keys::CellId;
use pour_proto::v1::CellInfo;
use pour_sim::cell::Scenario;
use pour_sim::container::Container;

struct Counting;

thread_local! {
    /// Count this thread's allocations (the test's, in its measured half).
    static COUNTING: ThreadFlag<bool> = const { ThreadFlag::new(false) };
    /// This thread is inside the model call.
    static IN_MODEL: ThreadFlag<bool> = const { ThreadFlag::new(false) };
}

static ENGINE_ALLOCS: AtomicU64 = AtomicU64::new(0);
static MODEL_ALLOCS: AtomicU64 = AtomicU64::new(0);

fn count() {
    let flag = |f: &'static std::thread::LocalKey<ThreadFlag<bool>>| f.try_with(ThreadFlag::get);
    if flag(&COUNTING) == Ok(true) {
        if flag(&IN_MODEL) == Ok(true) {
            MODEL_ALLOCS.fetch_add(1, Ordering::Relaxed);
        } else {
            ENGINE_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` with this thread's allocations left out of the count.
fn uncounted<T>(f: impl FnOnce() -> T) -> T {
    let was = COUNTING.with(|c| c.replace(false));
    let r = f();
    COUNTING.with(|c| c.set(was));
    r
}

/// The committed model, its calls' allocations counted apart.
struct Attributed(OnnxModel);

impl Attributed {
    fn inside<T>(&mut self, f: impl FnOnce(&mut OnnxModel) -> T) -> T {
        let was = IN_MODEL.with(|c| c.replace(true));
        let r = f(&mut self.0);
        IN_MODEL.with(|c| c.set(was));
        r
    }
}

impl Model for Attributed {
    type Error = ModelError;

    fn id(&self) -> &str {
        Model::id(&self.0)
    }

    fn norm(&self) -> Normalization {
        Model::norm(&self.0)
    }

    fn zero_state(&self) -> LstmState {
        Model::zero_state(&self.0)
    }

    fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        states: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, ModelError> {
        self.inside(|m| m.step(frames, states))
    }

    fn step_batch(&mut self, batch: &mut StepBatch) -> Result<(), ModelError> {
        self.inside(|m| m.step_batch(batch))
    }

    fn window(&mut self, audio: &[f32], ft: &[f32], frames: usize) -> Result<Vec<f32>, ModelError> {
        self.inside(|m| m.window(audio, ft, frames))
    }
}

const T0: i64 = 1_700_000_000_000_000_000;
const CELLS: usize = 6;
const SECONDS: f64 = 4.0;
/// Most allocations of one model call, whatever its batch: ONNX Runtime's
/// Rust wrapper makes 10 (ort 2.0.0-rc.15: one per input value, two per
/// output value), none of them per row.
const MODEL_CALL_ALLOCS: u64 = 12;

/// Encoded (is_audio, bytes, arrival) messages of one simulated pour.
fn messages(container: usize, seed: u64) -> Vec<(bool, Vec<u8>, i64)> {
    let scenario = Scenario::new(Container::builtin(container).unwrap(), seed);
    common::encoded_pour(scenario, T0, SECONDS)
}

#[test]
fn the_engine_allocates_nothing_per_cell_hop_once_warm() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    let model = OnnxModel::load(&path).expect("models/mpnet.onnx and ORT_DYLIB_PATH");
    let mut engine = Engine::new(EngineConfig::default(), Attributed(model));
    let ids: Vec<CellId> = (0..CELLS)
        .map(|i| CellId::new("lab", &format!("c{i}")).unwrap())
        .collect();
    // Three pours (three containers), each streamed by two cells; the
    // first three cells are told their container.
    let pours: Vec<_> = (1..=3).map(|c| messages(c, 10 + c as u64)).collect();
    let mut out = Vec::new();
    for (i, id) in ids.iter().enumerate().take(3) {
        let info = CellInfo {
            container: Some(Container::builtin(i + 1).unwrap().to_spec()),
            ..CellInfo::default()
        };
        engine.handle(id, Inbound::Info(info), T0, &mut out);
    }
    let steps = pours[0].len();
    assert!(pours.iter().all(|p| p.len() == steps));
    let (mut estimates, mut statuses_with_container, mut calls_from) = (0u64, 0u64, 0);
    for k in 0..steps {
        let (is_audio, _, t) = pours[0][k];
        assert!(
            pours.iter().all(|p| p[k].0 == is_audio && p[k].2 == t),
            "the pours' messages come in lockstep"
        );
        if k == steps / 2 {
            calls_from = engine.stats.batches;
            COUNTING.with(|c| c.set(true));
        }
        for (i, id) in ids.iter().enumerate() {
            let bytes = &pours[i % 3][k].1;
            let msg = uncounted(|| match is_audio {
                true => Inbound::Audio(bytes.clone()),
                false => Inbound::Ft(bytes.clone()),
            });
            engine.handle(id, msg, t, &mut out);
        }
        if !is_audio {
            engine.run_due(t, &mut out).unwrap();
            engine.tick(t, &mut out);
            if COUNTING.with(ThreadFlag::get) {
                for (_, o) in &out {
                    match o {
                        Outbound::Estimate(_) => estimates += 1,
                        Outbound::Status(s) if !s.container_id.is_empty() => {
                            statuses_with_container += 1;
                        }
                        _ => {}
                    }
                }
            }
            out.clear();
        }
    }
    COUNTING.with(|c| c.set(false));
    let calls = engine.stats.batches - calls_from;
    let engine_allocs = ENGINE_ALLOCS.load(Ordering::Relaxed);
    let model_allocs = MODEL_ALLOCS.load(Ordering::Relaxed);
    eprintln!(
        "measured half: {estimates} cell-hops in {calls} model calls (largest batch {}); \
         engine {engine_allocs} allocations ({statuses_with_container} statuses with a \
         container id), model calls {model_allocs} ({:.1} per call); \
         {:.3} per cell-hop in all",
        engine.stats.largest_batch,
        model_allocs as f64 / calls.max(1) as f64,
        (engine_allocs + model_allocs) as f64 / estimates.max(1) as f64,
    );
    // Every cell made an estimate every hop, all cells in one batch.
    assert!(estimates >= CELLS as u64 * 110, "{estimates} cell-hops");
    assert_eq!(
        estimates,
        CELLS as u64 * calls,
        "one batch of all cells per hop"
    );
    assert_eq!(engine.stats.largest_batch, CELLS);
    // The engine itself: nothing per cell-hop, only the statuses' ids.
    assert!(
        engine_allocs <= statuses_with_container,
        "the engine allocated {engine_allocs} times in {estimates} cell-hops \
         (statuses with a container id: {statuses_with_container})"
    );
    // The model call: a few per call, not per cell.
    assert!(
        model_allocs <= MODEL_CALL_ALLOCS * calls,
        "{model_allocs} allocations in {calls} model calls"
    );
}
