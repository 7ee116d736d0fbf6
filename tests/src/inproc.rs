//! The service's engine (MP-Net on ONNX Runtime) and a simulated cell in one
//! loop, without Zenoh, in 4 ms steps of a simulated host clock: for tests
//! that tamper with what travels between them (a dropped stop, a sender's
//! clock off or stepped, a stream cut).

use pour_edge::bridge::BridgeConfig;
use pour_edge::simcell::{SimCell, SimCellConfig};
use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_proto::v1::{GroundTruth, PourCommand, PourState, PourStatus, TargetRequest};
use pour_sim::container::Container;
use pour_sim::wire::WireMessage;
use prost::Message;

pub const MS: i64 = 1_000_000;
pub const STEP_NS: i64 = 4 * MS;

/// One cell and the engine that serves it.
pub struct Bench {
    pub engine: Engine,
    pub sim: SimCell,
    pub id: CellId,
    /// The host clock (the service's and, unless a test shifts it, the cell's).
    pub t: i64,
    pub truth: Option<GroundTruth>,
    pub status: Option<PourStatus>,
    /// When the engine last published an estimate for the cell.
    pub last_estimate_ns: Option<i64>,
    out: Vec<(CellId, Outbound)>,
}

impl std::fmt::Debug for Bench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bench")
            .field("id", &self.id)
            .field("t", &self.t)
            .field("state", &self.state())
            .finish()
    }
}

impl Bench {
    /// Container `container` (built-in number), clean, seed `seed`.
    pub fn new(container: usize, seed: u64) -> Self {
        Self::repeating(container, seed, None)
    }

    /// The same, pouring again (the target emptied, the bottle refilled)
    /// once the robot has been upright `repeat_after_s` after a pour.
    pub fn repeating(container: usize, seed: u64, repeat_after_s: Option<f64>) -> Self {
        let model = OnnxModel::load(&crate::repo().join("models/mpnet.onnx"))
            .expect("the model loads (ORT_DYLIB_PATH set by make test)");
        let engine = Engine::new(EngineConfig::default(), model);
        let cfg = SimCellConfig {
            container: Container::builtin(container).expect("a built-in container"),
            liquid: pour_sim::material::Liquid::WATER,
            noise: None,
            seed,
            repeat_after_s,
            bridge: BridgeConfig::default(),
        };
        let t = 1_700_000_000_000_000_000;
        let sim = SimCell::new(cfg, t).expect("a simulated cell");
        let id = CellId::new("lab", "c1").unwrap();
        let mut bench = Self {
            engine,
            sim,
            id,
            t,
            truth: None,
            status: None,
            last_estimate_ns: None,
            out: Vec::new(),
        };
        let info = Inbound::Info(bench.sim.info(&bench.id, &[]));
        bench.engine.handle(&bench.id, info, t, &mut bench.out);
        bench
    }

    /// Sets a target of `h_air_mm` and starts the pour.
    pub fn start(&mut self, h_air_mm: f32) {
        let (tx, _rx) = tokio::sync::oneshot::channel();
        let req = TargetRequest::start_at_h_air_mm(h_air_mm);
        self.engine
            .handle(&self.id, Inbound::Target(req, tx), self.t, &mut self.out);
    }

    /// One step. Each sensor message passes `sensors`, which may change it
    /// or drop it (false); each robot command passes `robot` likewise. The
    /// bridge's reports go back to the engine.
    pub fn step(
        &mut self,
        mut sensors: impl FnMut(&mut WireMessage) -> bool,
        mut robot: impl FnMut(i64, &PourCommand) -> bool,
    ) {
        self.t += STEP_NS;
        let mut msgs = Vec::new();
        self.sim
            .advance_to(self.t, |m| msgs.push(m))
            .expect("the simulation steps");
        for mut m in msgs {
            if let WireMessage::Truth(g) = &m {
                self.truth = Some(*g);
                continue;
            }
            if !sensors(&mut m) {
                continue;
            }
            let inbound = match m {
                WireMessage::Audio(a) => Inbound::Audio(a.encode_to_vec()),
                WireMessage::Ft(f) => Inbound::Ft(f.encode_to_vec()),
                WireMessage::Scale(s) => Inbound::Scale(s.encode_to_vec()),
                WireMessage::Truth(_) => continue,
            };
            self.engine.handle(&self.id, inbound, self.t, &mut self.out);
        }
        self.engine
            .run_due(self.t, &mut self.out)
            .expect("the model runs");
        self.engine.tick(self.t, &mut self.out);
        for (_, o) in std::mem::take(&mut self.out) {
            match o {
                Outbound::Robot(cmd) if robot(self.t, &cmd) => self.sim.command(&cmd, self.t),
                Outbound::Status(s) => self.status = Some(s),
                Outbound::Estimate(_) => self.last_estimate_ns = Some(self.t),
                _ => {}
            }
        }
        if let Some(report) = self.sim.bridge.report(self.t, false) {
            let inbound = Inbound::Robot(report.encode_to_vec());
            self.engine.handle(&self.id, inbound, self.t, &mut self.out);
        }
    }

    pub fn state(&self) -> PourState {
        self.status
            .as_ref()
            .and_then(|s| PourState::try_from(s.state).ok())
            .unwrap_or(PourState::Unspecified)
    }

    /// The pour has ended (Done, Aborted or Fault).
    pub fn ended(&self) -> bool {
        matches!(
            self.state(),
            PourState::Done | PourState::Aborted | PourState::Fault
        )
    }
}

/// Moves a sensor message's acquisition time by `offset_ns` (a sender's
/// clock that is off).
pub fn shift(m: &mut WireMessage, offset_ns: i64) {
    match m {
        WireMessage::Audio(a) => a.first_sample_time_ns += offset_ns,
        WireMessage::Ft(f) => f.first_sample_time_ns += offset_ns,
        WireMessage::Scale(s) => s.time_ns += offset_ns,
        WireMessage::Truth(g) => g.time_ns += offset_ns,
    }
}
