//! Closed loop without Zenoh: a simulated cell's wire messages go through the
//! aligner, the committed MP-Net (ONNX Runtime) and the controller, whose
//! robot commands drive the simulated robot. The pour must end near its
//! target; a bottle that runs dry before it must fault the pour, saying so.

use std::path::PathBuf;

use pour_geometry::ContainerShape;
use pour_inference::cell::{CellConfig, CellPipeline, Mode};
use pour_inference::controller::Action;
use pour_inference::model::{LstmState, Model};
use pour_inference::runner::OnnxModel;
use pour_proto::v1::{CommandKind, PourState, ScaleReading, Target};
use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::robot::RobotCommand;
use pour_sim::wire::{WireEncoder, WireMessage};

const T0: i64 = 1_700_000_000_000_000_000;

fn model_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx")
}

struct Outcome {
    state: PourState,
    fault_reason: String,
    /// Simulated time when the pour ended, and when the bottle ran empty.
    ended_s: f64,
    bottle_empty_s: Option<f64>,
    final_truth_mm: f64,
    final_estimate_mm: f32,
    target_mm: f32,
    profile_error_mm: Option<f32>,
    estimates: usize,
    /// The filter's rate at its third estimate with a sigma (the flow just
    /// established), and the true level's over the 0.5 s before, mm/s.
    onset_rates_mm_s: Option<(f32, f64)>,
}

/// A pour that must end Done.
fn pour(container: usize, seed: u64, target_mm: f32, mode: Mode) -> Outcome {
    let model = OnnxModel::load(&model_path()).expect("the committed model loads");
    let o = run(
        model,
        (container, seed, target_mm),
        mode,
        Scenario::fill_the_bottle,
        |s| s,
        0.0,
    );
    assert_eq!(o.state, PourState::Done, "the pour did not finish");
    o
}

/// A pour in the scenario `setup` makes of the container's.
fn run<M: Model>(
    mut model: M,
    (container, seed, target_mm): (usize, u64, f32),
    mode: Mode,
    setup: impl FnOnce(Scenario) -> Scenario,
    scale_seen: impl Fn(ScaleReading) -> ScaleReading,
    linger_s: f64,
) -> Outcome {
    let c = Container::builtin(container).unwrap();
    let spec = c.to_spec();
    let scenario = setup(Scenario::new(c, seed));
    let mic = scenario.mic_rate_hz;
    let mut cell = Cell::new(scenario).unwrap();
    let mut enc = WireEncoder::new(mic, T0).unwrap();
    let cfg = CellConfig {
        mode,
        ..CellConfig::default()
    };
    let mut pipe = CellPipeline::new(
        cfg,
        model.norm(),
        Some(ContainerShape::from_spec(&spec).unwrap()),
        model.zero_state(),
        model.id().to_owned(),
    );
    let mut out = StepOutput::default();
    let mut actions = Vec::new();
    let mut estimates = 0;
    let mut last_estimate = f32::NAN;
    let mut profile_error = None;
    let mut started = false;
    let mut bottle_empty_s = None;
    let mut done_s: Option<f64> = None;
    let mut truth_course = std::collections::VecDeque::new();
    let mut onset_rates = None;
    let mut with_sigma = 0;
    while cell.time_s() < 90.0 {
        cell.step(0.001, &mut out);
        if started && bottle_empty_s.is_none() && cell.truth().source_volume_ml < 0.5 {
            bottle_empty_s = Some(cell.time_s());
        }
        let now = T0 + (cell.time_s() * 1e9) as i64 + 2_000_000;
        truth_course.push_back((cell.time_s(), cell.truth().h_air_mm));
        while truth_course.len() > 500 {
            truth_course.pop_front();
        }
        let mut msgs = Vec::new();
        enc.encode(&out, |m| msgs.push(m)).unwrap();
        for m in &msgs {
            match m {
                WireMessage::Audio(a) => pipe.push_audio(a, now).unwrap(),
                WireMessage::Ft(f) => pipe.push_ft(f, now).unwrap(),
                WireMessage::Scale(s) => pipe.push_scale(&scale_seen(*s), now),
                WireMessage::Truth(_) => {}
            }
        }
        if !started && cell.time_s() > 1.0 {
            let t = Target::h_air_mm(target_mm);
            pipe.set_target(t, now, &mut actions).unwrap();
            pipe.command(CommandKind::Start, now, &mut actions).unwrap();
            started = true;
        }
        pipe.tick(now, &mut actions);
        while let Some(frame) = pipe.next_frame() {
            let h = match pipe.mode() {
                Mode::Streaming => {
                    let mut state = pipe.state.clone();
                    let y = model
                        .step(&[(&frame.audio, &frame.ft)], &mut [&mut state])
                        .unwrap();
                    pipe.state = state;
                    Some(y[0])
                }
                Mode::Window { .. } => pipe
                    .window_due(&frame)
                    .map(|(a, f, n)| *model.window(&a, &f, n).unwrap().last().unwrap()),
            };
            if let Some(h) = h {
                let o = pipe.on_estimate(&frame, h, now);
                estimates += 1;
                let e = o.estimate.unwrap();
                last_estimate = e.h_air_smoothed_mm;
                with_sigma += usize::from(e.sigma_mm > 0.0);
                if onset_rates.is_none()
                    && with_sigma == 3
                    && let (Some(a), Some(b)) = (truth_course.front(), truth_course.back())
                {
                    let truth_rate = (b.1 - a.1) / (b.0 - a.0).max(1e-3);
                    onset_rates = Some((e.dh_air_dt_mm_s, truth_rate));
                }
                if std::env::var("TRACE").is_ok() && estimates % 10 == 0 {
                    eprintln!(
                        "{:.2} s {:?} raw {:.1} smooth {:.1} truth {:.1} rate {:.1}",
                        cell.time_s(),
                        pipe.controller.state(),
                        e.h_air_mm,
                        e.h_air_smoothed_mm,
                        cell.truth().h_air_mm,
                        e.dh_air_dt_mm_s
                    );
                }
                actions.extend(o.actions);
            }
        }
        for a in actions.drain(..) {
            match a {
                Action::Robot(CommandKind::Start) => cell.command(RobotCommand::Start),
                Action::Robot(CommandKind::Stop | CommandKind::Abort) => {
                    cell.command(RobotCommand::Stop)
                }
                _ => {}
            }
        }
        if pipe.controller.state() == PourState::Done && done_s.is_none() {
            last_estimate = pipe.controller.status().final_h_air_mm;
            profile_error = pipe
                .profile_message(now, true)
                .and_then(|p| p.mean_radius_error_mm);
            done_s = Some(cell.time_s());
        }
        if done_s.is_some_and(|t| cell.time_s() >= t + linger_s) {
            break;
        }
        if matches!(
            pipe.controller.state(),
            PourState::Fault | PourState::Aborted
        ) {
            break;
        }
    }
    Outcome {
        state: pipe.controller.state(),
        fault_reason: pipe.controller.status().fault_reason.clone(),
        ended_s: cell.time_s(),
        bottle_empty_s,
        final_truth_mm: cell.truth().h_air_mm,
        final_estimate_mm: last_estimate,
        target_mm,
        profile_error_mm: profile_error,
        estimates,
        onset_rates_mm_s: onset_rates,
    }
}

#[test]
fn streaming_pours_end_near_their_target() {
    for (container, seed, target) in [(1, 11, 50.0), (3, 12, 70.0)] {
        let o = pour(container, seed, target, Mode::Streaming);
        let err = o.final_truth_mm - f64::from(o.target_mm);
        eprintln!(
            "container {container}: target {target} mm, true final {:.1} mm, estimate {:.1} mm, \
             profile error {:?} mm, {} estimates",
            o.final_truth_mm, o.final_estimate_mm, o.profile_error_mm, o.estimates
        );
        assert!(err.abs() < 6.0, "container {container}: off by {err:.1} mm");
        let est_err = f64::from(o.final_estimate_mm) - o.final_truth_mm;
        assert!(
            est_err.abs() < 6.0,
            "container {container}: final estimate off by {est_err:.1} mm"
        );
        let profile = o.profile_error_mm.expect("a final profile");
        assert!(
            profile < 8.0,
            "container {container}: profile off by {profile:.1} mm"
        );
        assert!(o.estimates > 500);
    }
}

#[test]
fn a_pour_to_the_brim_reconstructs_its_container() {
    // A round-bottomed cylinder and a flared cup, poured to 10 % air (the
    // shape study's pours): before the flow is established the estimate is
    // the model's guess, and samples taken then made the bottom of every
    // profile millimetres too narrow.
    for (container, seed) in [(2, 21), (5, 22)] {
        let height = Container::builtin(container).unwrap().height_mm() as f32;
        let o = pour(container, seed, 0.1 * height, Mode::Streaming);
        let profile = o.profile_error_mm.expect("a final profile");
        eprintln!("container {container}: profile off by {profile:.2} mm");
        assert!(
            profile < 1.5,
            "container {container}: profile off by {profile:.2} mm"
        );
    }
}

#[test]
fn window_mode_also_closes_the_loop() {
    let o = pour(2, 13, 45.0, Mode::Window { every_hops: 5 });
    let err = o.final_truth_mm - f64::from(o.target_mm);
    eprintln!(
        "window mode: true final {:.1} mm, {} estimates",
        o.final_truth_mm, o.estimates
    );
    assert!(err.abs() < 8.0, "off by {err:.1} mm");
}

#[test]
fn a_bottle_that_runs_dry_faults_the_pour_and_says_why() {
    // 80 ml in the bottle, for a target that needs far more.
    let model = OnnxModel::load(&model_path()).expect("the committed model loads");
    let o = run(
        model,
        (1, 14, 20.0),
        Mode::Streaming,
        |s| Scenario {
            source_fill_ml: Some(80.0),
            ..s
        },
        |s| s,
        0.0,
    );
    let empty = o.bottle_empty_s.expect("the bottle ran empty");
    eprintln!(
        "dry bottle: empty at {empty:.2} s, {:?} at {:.2} s ({:.2} s later): {}; air column {:.1} mm",
        o.state,
        o.ended_s,
        o.ended_s - empty,
        o.fault_reason,
        o.final_truth_mm
    );
    assert_eq!(o.state, PourState::Fault);
    assert!(
        o.fault_reason.contains("bottle is empty"),
        "{}",
        o.fault_reason
    );
    // The flow's tail and the 2 s without growth, not the 75 s limit.
    assert!(o.ended_s - empty < 4.0, "{:.2} s", o.ended_s - empty);
    assert!(o.final_truth_mm > 20.0, "it never reached its target");
}

/// The example of a model that contradicts the others: it answers
/// 42.5 mm whatever it hears (a contract-following model gone wrong, or an
/// audio-only model's guess before the flow), with the committed model's
/// normalisation.
struct Stuck(pour_features::contract::Normalization);

impl Model for Stuck {
    type Error = std::convert::Infallible;
    fn id(&self) -> &str {
        "stuck@1"
    }
    fn norm(&self) -> pour_features::contract::Normalization {
        self.0
    }
    fn zero_state(&self) -> LstmState {
        LstmState {
            h: vec![0.0; 4],
            c: vec![0.0; 4],
        }
    }
    fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        _: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, Self::Error> {
        Ok(vec![42.5; frames.len()])
    }
    fn window(&mut self, _: &[f32], _: &[f32], frames: usize) -> Result<Vec<f32>, Self::Error> {
        Ok(vec![42.5; frames])
    }
}

#[test]
fn a_model_stuck_below_the_target_is_outvoted_by_the_scale_from_the_flow_onset() {
    // A 60 mm target in the empty glass (127 mm of air): the model says
    // 42.5 mm, past the target, from the first frame.
    let norm = OnnxModel::load(&model_path()).unwrap().info.norm;
    let o = run(
        Stuck(norm),
        (1, 15, 60.0),
        Mode::Streaming,
        Scenario::fill_the_bottle,
        |s| s,
        0.0,
    );
    let err = o.final_truth_mm - 60.0;
    eprintln!(
        "stuck model: {:?} at {:.1} s, true final {:.1} mm (target 60), {}",
        o.state, o.ended_s, o.final_truth_mm, o.fault_reason
    );
    assert_eq!(o.state, PourState::Done, "{}", o.fault_reason);
    // The scale alone (1 Hz, late) carries the pour to its target.
    assert!(err.abs() < 8.0, "off by {err:.1} mm");
    // ...and from the moment the flow is established, the filter knows how
    // fast the level falls: the readings that weighed liquid before it tell.
    let (rate, truth) = o.onset_rates_mm_s.expect("an estimate with a sigma");
    eprintln!("rate at the onset {rate:.2} mm/s, the level's {truth:.2}");
    assert!(
        truth < -1.0 && (f64::from(rate) - truth).abs() < 0.5 * truth.abs(),
        "rate {rate:.2} mm/s at the onset, the level's {truth:.2}"
    );
}

/// An operator places the cup and starts at once: the scale (1 Hz, late by
/// its delay and its settling) still shows the empty pan in readings
/// stamped up to 1.3 s after the cup went on, and the cup appears in a
/// reading after the start. Taken for liquid, its mass made the flow look
/// established before any flowed, and then stopped (the dry-bottle fault).
#[test]
fn a_cup_placed_just_before_the_start_is_not_taken_for_the_flow() {
    let cup_g = f64::from(Container::builtin(2).unwrap().to_spec().mass_g);
    let placed_ns = T0 + 900_000_000; // the start is at 1.0 s
    let swapped = |mut s: ScaleReading| {
        if s.time_ns < placed_ns + 1_300_000_000 {
            s.mass_g -= cup_g;
        }
        s
    };
    for seed in [21, 22, 23] {
        let model = OnnxModel::load(&model_path()).expect("the committed model loads");
        let o = run(
            model,
            (2, seed, 50.0),
            Mode::Streaming,
            Scenario::fill_the_bottle,
            swapped,
            0.0,
        );
        let err = o.final_truth_mm - 50.0;
        eprintln!(
            "cup placed before the start, seed {seed}: {:?} {}, true final {:.1} mm",
            o.state, o.fault_reason, o.final_truth_mm
        );
        assert_eq!(o.state, PourState::Done, "seed {seed}: {}", o.fault_reason);
        assert!(err.abs() < 5.0, "seed {seed}: off by {err:.1} mm");
    }
}

/// After a pour ends Done the robot returns upright and the last drops
/// settle on the scale: none of it is liquid moving without a command.
#[test]
fn a_cell_stays_done_after_its_pour() {
    for (container, seed) in [(1, 31), (2, 32), (3, 33)] {
        let model = OnnxModel::load(&model_path()).expect("the committed model loads");
        let o = run(
            model,
            (container, seed, 60.0),
            Mode::Streaming,
            Scenario::fill_the_bottle,
            |s| s,
            15.0,
        );
        assert_eq!(
            o.state,
            PourState::Done,
            "container {container}: {} at {:.1} s",
            o.fault_reason,
            o.ended_s
        );
    }
}
