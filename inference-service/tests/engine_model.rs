//! The engine with a small pure model in place of MP-Net, so no ONNX
//! Runtime is needed: several cells' frames go through the model in one
//! batch, each keeping its own state; a new pour starts from a zero state;
//! estimates are published; a pour is stopped at its target and ends Done.

use std::convert::Infallible;

use pour_features::contract::{FT_PER_FRAME, FT_VALUES, Normalization};
use pour_inference::cell::{CellConfig, Mode};
use pour_inference::engine::{Engine, EngineConfig, Estimate, Inbound, Outbound};
use pour_inference::model::{LstmState, Model};
use pour_proto::keys::CellId;
use pour_proto::v1::{
    AudioFrame, CommandKind, PourState, StopCause, Target, TargetRequest, Wrench, WrenchBatch,
};
use prost::Message;

const T0: i64 = 1_700_000_000_000_000_000;
const HOP_NS: i64 = 16_000_000;
/// Messages arrive this long after their last sample was acquired.
const TRANSIT_NS: i64 = 20_000_000;
const MM_PER_N: f32 = 10.0;

/// A tiny recurrent model: its state follows the frame's mean vertical
/// force (N) half of the way every hop, and the air column it reports is
/// `MM_PER_N` times that state (the liquid still in the bottle stands for
/// the room still in the container).
struct Gauge;

impl Gauge {
    fn advance(ft: &[f32], state: &mut LstmState) -> f32 {
        let fz = &ft[2 * FT_PER_FRAME..3 * FT_PER_FRAME];
        let force = fz.iter().sum::<f32>() / FT_PER_FRAME as f32;
        state.h[0] += 0.5 * (force - state.h[0]);
        state.c[0] += 1.0;
        MM_PER_N * state.h[0]
    }
}

impl Model for Gauge {
    type Error = Infallible;

    fn id(&self) -> &str {
        "gauge@1"
    }

    fn norm(&self) -> Normalization {
        // F/T in plain newtons: the model reads the force itself.
        Normalization {
            ft_mean: [0.0; 6],
            ft_std: [1.0; 6],
            ..Normalization::PAPER
        }
    }

    fn zero_state(&self) -> LstmState {
        LstmState {
            h: vec![0.0],
            c: vec![0.0],
        }
    }

    fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        states: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, Infallible> {
        Ok(frames
            .iter()
            .zip(states.iter_mut())
            .map(|((_, ft), s)| Self::advance(ft, s))
            .collect())
    }

    fn window(
        &mut self,
        _audio: &[f32],
        ft: &[f32],
        frames: usize,
    ) -> Result<Vec<f32>, Infallible> {
        let mut s = self.zero_state();
        Ok(ft
            .chunks(FT_VALUES)
            .take(frames)
            .map(|f| Self::advance(f, &mut s))
            .collect())
    }
}

/// One cell's sensors: a hop of silence and a hop of F/T at a given
/// vertical force per call.
#[derive(Default)]
struct Sensors {
    hop: u64,
}

impl Sensors {
    /// The hop's two messages and when they arrive.
    fn next(&mut self, force_n: f32) -> (i64, [Inbound; 2]) {
        let k = self.hop;
        self.hop += 1;
        let t = T0 + k as i64 * HOP_NS;
        let audio = AudioFrame {
            pcm_s16le: vec![0; 2 * 256],
            sample_rate_hz: 16_000,
            first_sample_time_ns: t,
            sequence: k,
            first_sample_index: k * 256,
            device: "test".into(),
        };
        let wrench = Wrench {
            force_z_n: force_n,
            ..Wrench::default()
        };
        let ft = WrenchBatch {
            samples: vec![wrench; FT_PER_FRAME],
            sample_rate_hz: 500.0,
            first_sample_time_ns: t,
            sequence: k,
            first_sample_index: k * FT_PER_FRAME as u64,
            ..WrenchBatch::default()
        };
        let arrival = t + HOP_NS + TRANSIT_NS;
        let msgs = [
            Inbound::Audio(audio.encode_to_vec()),
            Inbound::Ft(ft.encode_to_vec()),
        ];
        (arrival, msgs)
    }
}

/// One hop of `force_n` for `cell`, then the model and the timers, as a
/// worker does; returns the time.
fn hop(
    e: &mut Engine<Gauge>,
    cell: &CellId,
    sensors: &mut Sensors,
    force_n: f32,
    out: &mut Vec<(CellId, Outbound)>,
) -> i64 {
    let (now, msgs) = sensors.next(force_n);
    for m in msgs {
        e.handle(cell, m, now, out);
    }
    e.run_due(now, out).unwrap();
    e.tick(now, out);
    now
}

fn estimates<'a>(
    out: &'a [(CellId, Outbound)],
    cell: &'a CellId,
) -> impl Iterator<Item = &'a Estimate> {
    out.iter().filter_map(move |(id, o)| match o {
        Outbound::Estimate(e) if id == cell => Some(e),
        _ => None,
    })
}

fn robot_commands(out: &[(CellId, Outbound)]) -> Vec<CommandKind> {
    out.iter()
        .filter_map(|(_, o)| match o {
            Outbound::Robot(c) => CommandKind::try_from(c.kind).ok(),
            _ => None,
        })
        .collect()
}

/// Arms `cell` with an air-column target and starts the pour at once.
fn start(
    e: &mut Engine<Gauge>,
    cell: &CellId,
    mm: f32,
    now: i64,
    out: &mut Vec<(CellId, Outbound)>,
) {
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    let req = TargetRequest {
        target: Some(Target::h_air_mm(mm)),
        start: true,
    };
    e.handle(cell, Inbound::Target(req, tx), now, out);
    let reply = rx.try_recv().unwrap();
    assert!(reply.accepted, "{reply:?}");
    assert_eq!(reply.state, PourState::Pouring as i32);
}

fn close(got: f32, want: f32) -> bool {
    (got - want).abs() < 1e-3
}

#[test]
fn cells_share_a_batch_and_keep_their_own_state() {
    let mut e = Engine::new(EngineConfig::default(), Gauge);
    let cells: Vec<CellId> = (0..3)
        .map(|i| CellId::new("lab", &format!("c{i}")).unwrap())
        .collect();
    let mut sensors: Vec<Sensors> = (0..3).map(|_| Sensors::default()).collect();
    let mut out = Vec::new();
    for _ in 0..40 {
        let mut now = 0;
        for (i, (cell, s)) in cells.iter().zip(&mut sensors).enumerate() {
            let (t, msgs) = s.next(5.0 * (i + 1) as f32);
            for m in msgs {
                e.handle(cell, m, t, &mut out);
            }
            now = t;
        }
        e.run_due(now, &mut out).unwrap();
    }
    assert_eq!(e.cell_count(), 3);
    // One model call per hop for all three cells.
    assert_eq!(e.stats.largest_batch, 3);
    assert_eq!(e.stats.batched_frames, 3 * e.stats.batches);
    assert!(e.stats.batches >= 30, "{} batches", e.stats.batches);
    // Each cell's state followed its own force: 5, 10 and 15 N.
    for (i, cell) in cells.iter().enumerate() {
        let all: Vec<_> = estimates(&out, cell).collect();
        assert_eq!(all.len() as u64, e.stats.batches, "one estimate per batch");
        assert!(all.iter().all(|x| &*x.model_id == "gauge@1"));
        // The message that goes out carries it.
        assert!(
            all.iter()
                .all(|x| (*x).clone().into_message().model_id == "gauge@1")
        );
        let last = all.last().unwrap();
        assert!(close(last.h_air_mm, 50.0 * (i + 1) as f32), "{last:?}");
    }
}

/// One cell whose model has settled on an upright bottle (10 N, 0.5 s).
fn settled_at_10_n() -> (Engine<Gauge>, CellId, Sensors, Vec<(CellId, Outbound)>, i64) {
    let mut e = Engine::new(EngineConfig::default(), Gauge);
    let cell = CellId::new("lab", "c1").unwrap();
    let mut sensors = Sensors::default();
    let mut out = Vec::new();
    let mut now = 0;
    for _ in 0..30 {
        now = hop(&mut e, &cell, &mut sensors, 10.0, &mut out);
    }
    (e, cell, sensors, out, now)
}

#[test]
fn a_new_pour_starts_from_a_zero_state() {
    let (mut e, cell, mut sensors, mut out, now) = settled_at_10_n();
    let settled = estimates(&out, &cell).last().unwrap().h_air_mm;
    assert!(close(settled, 100.0), "{settled}");
    out.clear();
    start(&mut e, &cell, 60.0, now, &mut out);
    hop(&mut e, &cell, &mut sensors, 10.0, &mut out);
    // Half-way from zero to 10 N, not the 10 N the state had converged to.
    let first = estimates(&out, &cell).next().unwrap();
    assert!(close(first.h_air_mm, 50.0), "{first:?}");
    assert_eq!(first.pour_id, e.status(&cell).unwrap().pour_id);
}

#[test]
fn a_pour_is_stopped_at_its_target_and_ends_done() {
    let (mut e, cell, mut sensors, mut out, now) = settled_at_10_n();
    out.clear();
    start(&mut e, &cell, 60.0, now, &mut out);
    // The bottle loses 1 N a second (about 100 g/s) until the robot is told
    // to stop; then the flow ends.
    let mut force = 10.0;
    let mut stopped_at = None;
    for _ in 0..2000 {
        if stopped_at.is_none() {
            force -= 0.016;
        }
        hop(&mut e, &cell, &mut sensors, force, &mut out);
        if stopped_at.is_none() && robot_commands(&out).contains(&CommandKind::Stop) {
            stopped_at = Some(out.len());
        }
        if e.status(&cell).unwrap().state == PourState::Done as i32 {
            break;
        }
    }
    let status = e.status(&cell).unwrap().clone();
    assert_eq!(status.state, PourState::Done as i32, "{status:?}");
    assert_eq!(status.stop_cause, StopCause::Target as i32);

    // The stop went out when the estimate, led by its fall over the
    // stopping latency, reached the target.
    let stopped_at = stopped_at.unwrap();
    let at_stop = estimates(&out[..stopped_at], &cell).last().unwrap();
    assert!(
        (60.0..=70.0).contains(&at_stop.h_air_smoothed_mm),
        "{at_stop:?}"
    );
    assert!(at_stop.dh_air_dt_mm_s < -5.0, "{at_stop:?}");
    // The flow ended there: the pour's result is near the target.
    assert!(
        (status.final_h_air_mm - 60.0).abs() < 8.0,
        "{}",
        status.final_h_air_mm
    );

    // Estimates throughout, of this pour; the robot was started, kept
    // alive and stopped, in that order.
    let published: Vec<_> = estimates(&out, &cell).collect();
    assert!(published.len() > 200, "{} estimates", published.len());
    assert!(published.iter().all(|x| x.pour_id == status.pour_id));
    let robot = robot_commands(&out);
    assert_eq!(robot.first(), Some(&CommandKind::Start));
    let stop = robot.iter().position(|k| *k == CommandKind::Stop).unwrap();
    assert!(robot[1..stop].iter().all(|k| *k == CommandKind::Heartbeat));
    assert!(stop > 10, "{robot:?}");

    // The pour log hears of it once.
    let ended: Vec<_> = out
        .iter()
        .filter_map(|(_, o)| match o {
            Outbound::PourEnded(s) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(ended.len(), 1);
    assert_eq!(ended[0].status.state, PourState::Done as i32);
}

#[test]
fn window_cells_run_alone_from_a_zero_state() {
    let cfg = EngineConfig {
        cell: CellConfig {
            mode: Mode::Window { every_hops: 4 },
            ..CellConfig::default()
        },
        ..EngineConfig::default()
    };
    let mut e = Engine::new(cfg, Gauge);
    let cell = CellId::new("lab", "c1").unwrap();
    let mut sensors = Sensors::default();
    let mut out = Vec::new();
    for _ in 0..40 {
        hop(&mut e, &cell, &mut sensors, 10.0, &mut out);
    }
    let published: Vec<_> = estimates(&out, &cell).collect();
    // One estimate every fourth frame, none of them a streaming batch.
    assert!((8..=10).contains(&published.len()), "{}", published.len());
    assert_eq!(e.stats.batches, 0);
    assert!(close(published.last().unwrap().h_air_mm, 100.0));
}
