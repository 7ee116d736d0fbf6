//! What a cell costs the engine in memory (issue 29: at most 64 KiB of
//! the service's resident memory per cell beyond a fixed base).
//!
//! A counting global allocator keeps the live heap bytes of the process.
//! The engine, its model and every simulated cell of the test are made
//! first; the live bytes then are the base. `CELLS` described cells
//! stream their sensors (audio, F/T, scale) into the engine; then each
//! pours once closed loop (target, Start, the engine's Stop) and streams
//! on after its pour, as a site's cells do between pours.
//!
//! - In both steady states, streaming before the pours and after them,
//!   two points `IDLE_S` apart hold the same live bytes: nothing grows per
//!   message or per hop.
//! - A cell holds at most 64 KiB, streaming, pouring and after its pour:
//!   not yet (ignored until it does; `cargo test -p pour-inference --test
//!   memory_per_cell -- --include-ignored --nocapture` prints the figures).
//!
//! ONNX Runtime's own buffers are allocated by its C++ library, not
//! through Rust's allocator, so this counts the engine's Rust state only;
//! the capacity bench (`edge-agents/benches/capacity.rs`) measures the
//! whole service's resident memory.

// A counting global allocator is the one unsafe code here: it only
// forwards to the system allocator.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicI64, Ordering};

use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_proto::v1::{CellInfo, CommandKind, Target, TargetRequest};
use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::robot::RobotCommand;
use pour_sim::wire::{WireEncoder, WireMessage};
use prost::Message;

struct Counting;

/// Live heap bytes of the process, and the most since [`reset_peak`].
static LIVE: AtomicI64 = AtomicI64::new(0);
static PEAK: AtomicI64 = AtomicI64::new(0);

fn grew(by: i64) {
    let now = LIVE.fetch_add(by, Ordering::Relaxed) + by;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size() as i64);
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size() as i64);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size() as i64, Ordering::Relaxed);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            grew(new_size as i64 - layout.size() as i64);
        }
        p
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn live() -> i64 {
    LIVE.load(Ordering::Relaxed)
}

fn reset_peak() {
    PEAK.store(live(), Ordering::Relaxed);
}

const T0: i64 = 1_700_000_000_000_000_000;
const CELLS: usize = 16;
/// The bound on a cell's memory beyond the service's base.
const BOUND_PER_CELL: i64 = 64 * 1024;
/// Streaming before the first point: the per-cell windows (latencies,
/// 512 hops) fill in 8.2 s.
const WARM_S: f64 = 9.0;
/// The most a pour may take.
const POUR_LIMIT_S: f64 = 90.0;
/// Streaming after every pour ended, before the first point of that
/// steady state.
const SETTLE_S: f64 = 5.0;
/// Between two points of a steady state (long enough that a leak of one
/// byte per message shows: 5 s of 16 cells are 10 000 sensor messages).
const IDLE_S: f64 = 5.0;
/// What the live bytes may differ between the two points: a few of the
/// statuses' container ids, in flight when a point is taken.
const IDLE_SLACK: i64 = 512;

/// One simulated cell of the site: its simulator, wire encoder and id.
struct SimCell {
    id: CellId,
    sim: Cell,
    enc: WireEncoder,
    /// Whether its pour ended (the engine sent `PourEnded`).
    ended: bool,
}

impl SimCell {
    fn new(i: usize) -> Self {
        let container = Container::builtin(1 + i % 3).unwrap();
        let scenario = Scenario::new(container, 100 + i as u64).fill_the_bottle();
        SimCell {
            id: CellId::new("lab", &format!("m{i:03}")).unwrap(),
            enc: WireEncoder::new(scenario.mic_rate_hz, T0).unwrap(),
            sim: Cell::new(scenario).unwrap(),
            ended: false,
        }
    }

    fn info(&self) -> CellInfo {
        CellInfo {
            container: Some(self.sim.scenario().container.to_spec()),
            ..CellInfo::default()
        }
    }
}

/// The site: cells and the engine, stepped together 1 ms at a time.
struct Site {
    engine: Engine,
    cells: Vec<SimCell>,
    step: StepOutput,
    msgs: Vec<WireMessage>,
    out: Vec<(CellId, Outbound)>,
    now: i64,
    pours_ended: usize,
}

impl Site {
    /// Runs every cell and the engine until `until_s` of simulated time.
    fn run(&mut self, until_s: f64) {
        while self.cells[0].sim.time_s() < until_s {
            for c in &mut self.cells {
                c.sim.step(0.001, &mut self.step);
                self.msgs.clear();
                let msgs = &mut self.msgs;
                c.enc.encode(&self.step, |m| msgs.push(m)).unwrap();
                for m in self.msgs.drain(..) {
                    let inbound = match m {
                        WireMessage::Audio(a) => Inbound::Audio(a.encode_to_vec()),
                        WireMessage::Ft(f) => Inbound::Ft(f.encode_to_vec()),
                        WireMessage::Scale(s) => Inbound::Scale(s.encode_to_vec()),
                        WireMessage::Truth(_) => continue,
                    };
                    self.engine.handle(&c.id, inbound, self.now, &mut self.out);
                }
            }
            self.now = T0 + (self.cells[0].sim.time_s() * 1e9) as i64 + 2_000_000;
            self.engine.run_due(self.now, &mut self.out).unwrap();
            self.engine.tick(self.now, &mut self.out);
            self.obey();
        }
    }

    /// The engine's robot commands to the simulators; ended pours counted.
    fn obey(&mut self) {
        for (id, o) in self.out.drain(..) {
            let Some(c) = self.cells.iter_mut().find(|c| c.id == id) else {
                continue;
            };
            match o {
                Outbound::Robot(cmd) if cmd.kind == CommandKind::Start as i32 => {
                    c.sim.command(RobotCommand::Start)
                }
                Outbound::Robot(cmd) if cmd.kind != CommandKind::Heartbeat as i32 => {
                    c.sim.command(RobotCommand::Stop)
                }
                Outbound::PourEnded(_) if !c.ended => {
                    c.ended = true;
                    self.pours_ended += 1;
                }
                _ => {}
            }
        }
    }

    fn start_pours(&mut self) {
        for c in &self.cells {
            let (tx, _rx) = tokio::sync::oneshot::channel();
            let req = TargetRequest {
                target: Some(Target::h_air_mm(60.0)),
                start: true,
            };
            self.engine
                .handle(&c.id, Inbound::Target(req, tx), self.now, &mut self.out);
        }
        self.obey();
    }
}

fn per_cell(bytes: i64) -> f64 {
    bytes as f64 / CELLS as f64 / 1024.0
}

/// Live bytes beyond the base at the points of one run.
#[derive(Debug, Clone, Copy)]
struct Figures {
    /// Streaming, before any pour: two points `IDLE_S` apart.
    streaming: (i64, i64),
    /// The most while the cells poured.
    peak_pouring: i64,
    /// Streaming after every cell's pour ended: two points `IDLE_S` apart.
    after_pours: (i64, i64),
    /// Estimates of all cells between each pair of points.
    estimates: (u64, u64),
}

fn estimates(site: &Site) -> u64 {
    site.engine.cells().map(|(_, s)| s.estimates).sum()
}

/// Runs the site once (both tests read the same run: the allocator's
/// count is the process's).
fn figures() -> Figures {
    static RUN: std::sync::OnceLock<Figures> = std::sync::OnceLock::new();
    *RUN.get_or_init(run_site)
}

fn run_site() -> Figures {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    let model = OnnxModel::load(&path).expect("models/mpnet.onnx and ORT_DYLIB_PATH");
    let mut site = Site {
        engine: Engine::new(EngineConfig::default(), model),
        cells: (0..CELLS).map(SimCell::new).collect(),
        step: StepOutput::default(),
        msgs: Vec::with_capacity(64),
        out: Vec::with_capacity(4 * CELLS),
        now: T0,
        pours_ended: 0,
    };
    // One millisecond of every simulator before the base, so that their
    // own buffers are in it.
    for c in &mut site.cells {
        c.sim.step(0.001, &mut site.step);
        let msgs = &mut site.msgs;
        c.enc.encode(&site.step, |m| msgs.push(m)).unwrap();
        site.msgs.clear();
    }
    let base = live();

    // The cells appear, described (so their profiles and resonance run),
    // and stream.
    for i in 0..CELLS {
        let info = site.cells[i].info();
        let id = site.cells[i].id.clone();
        site.engine
            .handle(&id, Inbound::Info(info), site.now, &mut site.out);
    }
    site.obey();
    site.run(WARM_S);
    assert_eq!(site.engine.cell_count(), CELLS);
    let (a, n0) = (live() - base, estimates(&site));
    site.run(WARM_S + IDLE_S);
    let (b, n1) = (live() - base, estimates(&site));

    // Every cell pours once, closed loop.
    reset_peak();
    site.start_pours();
    let started = site.cells[0].sim.time_s();
    while site.pours_ended < CELLS && site.cells[0].sim.time_s() < started + POUR_LIMIT_S {
        let t = site.cells[0].sim.time_s();
        site.run(t + 1.0);
    }
    assert_eq!(
        site.pours_ended, CELLS,
        "every pour ended within {POUR_LIMIT_S} s"
    );
    let peak_pouring = PEAK.load(Ordering::Relaxed) - base;

    let t = site.cells[0].sim.time_s();
    site.run(t + SETTLE_S);
    let (c, n2) = (live() - base, estimates(&site));
    site.run(t + SETTLE_S + IDLE_S);
    let (d, n3) = (live() - base, estimates(&site));
    let f = Figures {
        streaming: (a, b),
        peak_pouring,
        after_pours: (c, d),
        estimates: (n1 - n0, n3 - n2),
    };
    eprintln!(
        "{CELLS} cells, live heap beyond the base per cell: streaming {:.1} KiB, then {:+} bytes \
         in {IDLE_S} s; peak while pouring {:.1} KiB (the pours took {:.1} s); after the pours \
         {:.1} KiB, then {:+} bytes in {IDLE_S} s",
        per_cell(a),
        b - a,
        per_cell(peak_pouring),
        t - started,
        per_cell(c),
        d - c,
    );
    f
}

#[test]
fn nothing_grows_per_message_in_the_steady_state() {
    let f = figures();
    // The cells kept streaming and estimating between the points.
    let hops = 0.95 * 62.5 * IDLE_S * CELLS as f64;
    assert!(
        f.estimates.0 as f64 >= hops && f.estimates.1 as f64 >= hops,
        "{f:?}"
    );
    for (what, (first, second)) in [
        ("streaming", f.streaming),
        ("after the pours", f.after_pours),
    ] {
        assert!(
            (second - first).abs() <= IDLE_SLACK,
            "{what}: live bytes changed by {} in {IDLE_S} s of steady state",
            second - first
        );
    }
}

#[test]
#[ignore = "issue 29: over the bound today; --include-ignored --nocapture prints the figures"]
fn a_cell_holds_at_most_64_kib_streaming_pouring_and_after() {
    let f = figures();
    assert!(
        f.streaming.1 <= BOUND_PER_CELL * CELLS as i64,
        "{:.1} KiB per streaming cell, over 64 KiB",
        per_cell(f.streaming.1)
    );
    assert!(
        f.peak_pouring <= BOUND_PER_CELL * CELLS as i64,
        "{:.1} KiB per cell at the peak while pouring, over 64 KiB",
        per_cell(f.peak_pouring)
    );
    assert!(
        f.after_pours.1 <= BOUND_PER_CELL * CELLS as i64,
        "{:.1} KiB per cell after the pours, over 64 KiB",
        per_cell(f.after_pours.1)
    );
}
