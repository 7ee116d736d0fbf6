//! One closed-loop pour without Zenoh or clocks: the edge agent's simulated
//! cell (robot bridge included) feeds the inference engine the wire bytes a
//! real cell publishes; the engine's robot commands drive the simulated
//! robot. Time is a loop variable, so a 40 s pour takes a fraction of a
//! second.

use std::path::Path;

use pour_edge::bridge::BridgeConfig;
use pour_edge::simcell::{SimCell, SimCellConfig};
use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::height::HeightConfig;
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_proto::v1::{ContainerProfile, PourState, PourStatus, TargetRequest};
use pour_sim::cell::Scenario;
use pour_sim::container::Container;
use pour_sim::material::Liquid;
use pour_sim::noise::NoiseConfig;
use pour_sim::params::AcousticRanges;
use pour_sim::source::SourceKind;
use pour_sim::wire::WireMessage;
use pour_sim_io::noise_file::parse_noise;
use prost::Message;

const T0: i64 = 1_700_000_000_000_000_000;
/// Host loop step: the agents publish about this often.
const STEP_NS: i64 = 4_000_000;
/// Network delay from the cell to the service.
const TRANSIT_NS: i64 = 2_000_000;
/// The operator sets the target this long after the cell comes up.
const START_AFTER_NS: i64 = 1_000_000_000;
/// A pour that has not ended by then is reported as it stands.
const LIMIT_NS: i64 = 120_000_000_000;

/// What a study varies; everything else about a pour is drawn from the seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    /// Built-in container 1-9.
    pub container: usize,
    pub target_h_air_mm: f32,
    /// `none`, `ego`, `pr2`, `babble`, `music`.
    pub noise: String,
    /// SNR of one loudspeaker at 1 m, dB.
    pub snr_db: f64,
    /// Loudspeaker distances, m (closer and more speakers: louder noise).
    pub speakers_m: Vec<f64>,
    pub source: SourceKind,
    /// Bottle mouth above the scale plane, mm.
    pub pour_height_mm: f64,
    /// Liquid in the target before the pour, mm.
    pub initial_fill_mm: f64,
    pub liquid: Liquid,
    /// The controller's stop rule: P(H_a <= target) a stopping latency
    /// ahead at which it stops.
    pub stop_probability: f32,
    /// Which of the cell's sensors reach the service.
    pub senses: Senses,
    /// The height filter's settings (the served defaults but in a sweep).
    pub height: HeightConfig,
    /// The simulator's acoustic randomisation (the original but in a sweep).
    pub acoustics: AcousticRanges,
}

/// Which sensors reach the service: a dead F/T sensor (unplugged before the
/// pour), or the sound alone (no F/T and no scale, as in a recording).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Senses {
    #[default]
    All,
    FtDead,
    SoundOnly,
}

impl Senses {
    pub fn label(self) -> &'static str {
        match self {
            Senses::All => "all",
            Senses::FtDead => "F/T dead",
            Senses::SoundOnly => "sound only",
        }
    }
}

impl Default for Condition {
    /// The paper's default: container 1, H_a 60 mm, robot noise at 5 dB from
    /// one loudspeaker, S1 from 310 mm into an empty container, water.
    fn default() -> Self {
        Self {
            container: 1,
            target_h_air_mm: 60.0,
            noise: "ego".into(),
            snr_db: 5.0,
            speakers_m: vec![1.0],
            source: SourceKind::S1,
            pour_height_mm: 310.0,
            initial_fill_mm: 0.0,
            liquid: Liquid::WATER,
            stop_probability: pour_inference::controller::ControllerConfig::default()
                .stop_probability,
            senses: Senses::All,
            height: HeightConfig::default(),
            acoustics: AcousticRanges::Original,
        }
    }
}

/// One run of a condition.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub condition: Condition,
    pub seed: u64,
}

/// One sample of a trial's course, for figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    pub t_s: f32,
    pub estimate_mm: f32,
    /// What the stop rule sees (smoothed, held monotone while flowing).
    pub smoothed_mm: f32,
    pub truth_mm: f32,
    /// The served estimate's standard deviation, mm.
    pub sigma_mm: f32,
    /// The share of the filter's information from the model, the scale
    /// and the resonance over the last second.
    pub weights: [f32; 3],
    /// The first resonance the tracker follows, Hz (0 when none).
    pub resonance_hz: f32,
    /// The air column the latest scale reading implies for a container of
    /// known mass, as the simulated scale weighs it (jet and all), mm.
    pub scale_air_mm: f32,
}

/// How a trial ended.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    pub outcome: PourState,
    /// The simulator's air column at the end, mm.
    pub true_h_air_mm: f32,
    /// Reached minus target, mm (negative: overfilled).
    pub h_error_mm: f32,
    /// Volume in the target minus the target's volume, ml.
    pub volume_error_ml: f32,
    /// The service's own figure for the end: what it believes it reached.
    pub estimated_h_air_mm: f32,
    pub simulated_s: f32,
    /// When the stop was sent, s into the trial (0: never).
    pub stop_sent_s: f32,
    /// Which rule sent the stop (`target`, `overfill guard`, `fault`, ...).
    pub stopped_by: Option<&'static str>,
    /// The container shape reconstructed from the pour, if one was.
    pub profile: Option<ContainerProfile>,
    /// Estimates against truth (empty unless asked for).
    pub trace: Vec<TracePoint>,
}

/// How the served estimate held against the truth over a pour's frames
/// once it carried an uncertainty (the flow established).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameScore {
    pub frames: usize,
    pub within_5mm: usize,
    /// |error| <= 2 sigma: an honest sigma holds on about 95 % of frames.
    pub within_2sigma: usize,
}

impl FrameScore {
    pub fn add(&mut self, o: FrameScore) {
        self.frames += o.frames;
        self.within_5mm += o.within_5mm;
        self.within_2sigma += o.within_2sigma;
    }
}

impl TrialResult {
    /// The frames of the trace (kept when asked for) scored against truth.
    pub fn frame_score(&self) -> FrameScore {
        let mut s = FrameScore::default();
        for (e, sigma) in self.scored_frames() {
            s.frames += 1;
            s.within_5mm += usize::from(e <= 5.0);
            s.within_2sigma += usize::from(e <= 2.0 * sigma);
        }
        s
    }

    /// |error| / sigma of the frames [`Self::frame_score`] scores.
    pub fn z_scores(&self) -> impl Iterator<Item = f32> + '_ {
        self.scored_frames().map(|(e, sigma)| e / sigma)
    }

    /// (|error|, sigma) of the frames that carry a sigma (the flow
    /// established), mm.
    fn scored_frames(&self) -> impl Iterator<Item = (f32, f32)> + '_ {
        self.trace
            .iter()
            .filter(|p| p.sigma_mm > 0.0 && p.truth_mm.is_finite() && p.smoothed_mm.is_finite())
            .map(|p| ((p.smoothed_mm - p.truth_mm).abs(), p.sigma_mm))
    }
}

impl Trial {
    fn cell_config(&self) -> anyhow::Result<(SimCellConfig, Scenario)> {
        let c = &self.condition;
        let container = Container::builtin(c.container)?;
        let noise = if c.noise == "none" {
            None
        } else {
            Some(NoiseConfig {
                kind: parse_noise(&c.noise)?,
                snr_db: c.snr_db,
                speaker_distances_m: c.speakers_m.clone(),
            })
        };
        let mut staging = Scenario::new(container.clone(), self.seed);
        staging.source = c.source;
        staging.pour_height_mm = c.pour_height_mm;
        staging.initial_fill_mm = c.initial_fill_mm;
        staging.acoustics = c.acoustics;
        // The experimenter fills the bottle before each pour.
        let staging = staging.fill_the_bottle();
        let cfg = SimCellConfig {
            container,
            liquid: c.liquid,
            noise,
            seed: self.seed,
            repeat_after_s: None,
            bridge: BridgeConfig::default(),
        };
        Ok((cfg, staging))
    }
}

/// Runs `trial` with the model at `model_path`; `trace` keeps the course.
pub fn run(model_path: &Path, trial: &Trial, trace: bool) -> anyhow::Result<TrialResult> {
    let model = OnnxModel::load(model_path)?;
    let mut engine_cfg = EngineConfig::default();
    engine_cfg.cell.controller.stop_probability = trial.condition.stop_probability;
    engine_cfg.cell.height = trial.condition.height;
    let mut engine = Engine::new(engine_cfg, model);
    let (cfg, staging) = trial.cell_config()?;
    let container = cfg.container.clone();
    let mut sim = SimCell::staged(cfg, staging, T0)?;
    let id = CellId::new("exp", "c1")?;
    let mut out = Vec::new();
    engine.handle(&id, Inbound::Info(sim.info(&id, &[])), T0, &mut out);
    let target_mm = trial.condition.target_h_air_mm;
    let mut truth = None;
    let mut started = false;
    let mut profile = None;
    let mut points = Vec::new();
    let mut last: Option<PourStatus> = None;
    let mut scale_air = f32::NAN;
    let mut t = T0;
    while t < T0 + LIMIT_NS {
        t += STEP_NS;
        let mut msgs = Vec::new();
        sim.advance_to(t, |m| msgs.push(m))?;
        let arrival = t + TRANSIT_NS;
        let senses = trial.condition.senses;
        for m in msgs {
            let inbound = match m {
                WireMessage::Audio(a) => Inbound::Audio(a.encode_to_vec()),
                WireMessage::Ft(_) if senses != Senses::All => continue,
                WireMessage::Scale(_) if senses == Senses::SoundOnly => continue,
                WireMessage::Ft(f) => Inbound::Ft(f.encode_to_vec()),
                WireMessage::Scale(s) => {
                    let held = (s.mass_g - container.mass_g).max(0.0);
                    scale_air = container.air_column_at_volume(held) as f32;
                    Inbound::Scale(s.encode_to_vec())
                }
                WireMessage::Truth(g) => {
                    truth = Some(g);
                    continue;
                }
            };
            engine.handle(&id, inbound, arrival, &mut out);
        }
        engine.run_due(arrival, &mut out)?;
        engine.tick(arrival, &mut out);
        let mut ended = false;
        for (_, o) in out.drain(..) {
            match o {
                Outbound::Robot(cmd) => sim.command(&cmd, arrival),
                Outbound::Profile(p) => profile = Some(p),
                Outbound::Estimate(e) if trace => points.push(TracePoint {
                    t_s: ((t - T0) as f64 / 1e9) as f32,
                    estimate_mm: e.h_air_mm,
                    smoothed_mm: e.h_air_smoothed_mm,
                    truth_mm: truth.map_or(f32::NAN, |g| g.h_air_mm),
                    sigma_mm: e.sigma_mm,
                    weights: e
                        .weights
                        .map_or([f32::NAN; 3], |w| [w.model, w.scale, w.physics]),
                    resonance_hz: e.resonance_hz,
                    scale_air_mm: scale_air,
                }),
                Outbound::Status(s) if started => {
                    ended |= matches!(
                        PourState::try_from(s.state),
                        Ok(PourState::Done | PourState::Aborted | PourState::Fault)
                    );
                    last = Some(s);
                }
                _ => {}
            }
        }
        // The bridge's acknowledgements, as its agent would publish them.
        if let Some(report) = sim.bridge.report(arrival, false) {
            engine.handle(
                &id,
                Inbound::Robot(report.encode_to_vec()),
                arrival,
                &mut out,
            );
        }
        if ended {
            break;
        }
        if !started && t >= T0 + START_AFTER_NS {
            started = true;
            let (tx, _rx) = tokio::sync::oneshot::channel();
            let req = TargetRequest::start_at_h_air_mm(target_mm);
            engine.handle(&id, Inbound::Target(req, tx), arrival, &mut out);
        }
    }
    // A pour still going at the limit is reported in the state it is in.
    let status = last.unwrap_or_default();
    let h = truth.map_or(f32::NAN, |g| g.h_air_mm);
    let volume = |air: f32| container.volume_at(container.height_mm() - f64::from(air));
    let seconds = |ns: i64| ((ns - T0) as f64 / 1e9) as f32;
    Ok(TrialResult {
        outcome: PourState::try_from(status.state).unwrap_or(PourState::Unspecified),
        true_h_air_mm: h,
        h_error_mm: h - target_mm,
        volume_error_ml: (volume(h) - volume(target_mm)) as f32,
        estimated_h_air_mm: status.final_h_air_mm,
        simulated_s: seconds(t),
        stop_sent_s: if status.stop_sent_ns > 0 {
            seconds(status.stop_sent_ns)
        } else {
            0.0
        },
        stopped_by: status.stop_cause_label(),
        profile,
        trace: points,
    })
}
