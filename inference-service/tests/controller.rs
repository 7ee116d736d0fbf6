//! The pour controller driven through whole pours with synthetic estimates
//! and clocks: the stop rule, outliers, stalls, heartbeats, targets.

use pour_geometry::ContainerShape;
use pour_inference::controller::{
    Action, CommandError, Controller, ControllerConfig, Observation, TargetError,
};
use pour_proto::v1::{
    CommandKind, ContainerSpec, PourState, ProfilePoint, StopCause, Target, target,
};

const MS: i64 = 1_000_000;
const HOP: i64 = 16 * MS;

fn mm(v: f32) -> Target {
    Target::h_air_mm(v)
}

fn ml(v: f32) -> Target {
    Target {
        value: Some(target::Value::VolumeMl(v)),
    }
}

fn cylinder() -> ContainerShape {
    ContainerShape::from_spec(&ContainerSpec {
        id: "cyl".into(),
        height_mm: 120.0,
        profile: vec![
            ProfilePoint {
                height_mm: 0.0,
                radius_mm: 40.0,
            },
            ProfilePoint {
                height_mm: 120.0,
                radius_mm: 40.0,
            },
        ],
        ..ContainerSpec::default()
    })
    .unwrap()
}

/// ml per mm of the cylinder (radius 40 mm).
const CYLINDER_ML_PER_MM: f32 = std::f32::consts::PI * 1.6;

/// A cell whose air column falls at `rate` mm/s from 110 mm once started
/// and keeps falling for `latency` after the stop (the robot's reaction);
/// with `scale`, a scale under the cylinder weighs what arrived.
struct Sim {
    ctl: Controller,
    now: i64,
    h: f32,
    rate: f32,
    latency: i64,
    stop_at: Option<i64>,
    robot: Vec<(i64, CommandKind)>,
    states: Vec<(i64, PourState)>,
    sensors: bool,
    scale: bool,
    /// The sigma the estimate states a stopping latency ahead, mm.
    sigma: f32,
    /// The F/T is heard (with `sensors`).
    ft: bool,
}

impl Sim {
    fn new() -> Self {
        Self {
            ctl: Controller::new(ControllerConfig::default(), Some(cylinder())),
            now: 1_000_000 * MS,
            h: 110.0,
            rate: 6.0,
            latency: 300 * MS,
            stop_at: None,
            robot: Vec::new(),
            states: Vec::new(),
            sensors: true,
            scale: true,
            sigma: 0.0,
            ft: true,
        }
    }

    fn apply(&mut self, actions: Vec<Action>) {
        for a in actions {
            match a {
                Action::Robot(k) => {
                    if k == CommandKind::Stop && self.stop_at.is_none() {
                        self.stop_at = Some(self.now);
                    }
                    self.robot.push((self.now, k));
                }
                Action::Status => self.states.push((self.now, self.ctl.state())),
                Action::PourEnded => {}
            }
        }
    }

    fn flowing(&self) -> bool {
        self.ctl.status().pour_started_ns > 0
            && self.stop_at.is_none_or(|t| self.now - t < self.latency)
    }

    /// One 16 ms hop, with a tick every 4 ms in between.
    fn hop(&mut self, estimate_offset: f32) {
        for _ in 0..4 {
            self.now += 4 * MS;
            let mut a = Vec::new();
            self.ctl.tick(self.now, &mut a);
            self.apply(a);
        }
        let rate = if self.flowing() { self.rate } else { 0.0 };
        self.h -= rate * 0.016;
        if self.sensors {
            self.ctl.saw_audio(self.now);
            if self.ft {
                self.ctl.saw_ft(self.now);
            }
            let mut a = Vec::new();
            self.ctl.observe(
                Observation {
                    t_ns: self.now,
                    h_air_mm: self.h + estimate_offset,
                    h_air_smoothed_mm: self.h + estimate_offset,
                    dh_dt_mm_s: -rate,
                    flowing: self.flowing(),
                    poured_g: None,
                    arrived_g: self.scale.then_some((110.0 - self.h) * CYLINDER_ML_PER_MM),
                    loudness: f32::NAN,
                    sigma_ahead_mm: self.sigma,
                },
                &mut a,
            );
            self.apply(a);
        }
    }

    fn start(&mut self, target: Target) {
        self.stop_at = None;
        self.h = 110.0;
        let mut a = Vec::new();
        self.ctl.set_target(target, self.now, &mut a).unwrap();
        self.apply(std::mem::take(&mut a));
        self.ctl
            .command(CommandKind::Start, self.now, &mut a)
            .unwrap();
        self.apply(a);
    }

    fn run_until_done(&mut self) {
        for _ in 0..3000 {
            self.hop(0.0);
            if self.ctl.state() == PourState::Done {
                return;
            }
        }
        panic!("no Done; states {:?}", self.states);
    }
}

#[test]
fn a_pour_stops_ahead_of_the_target_by_the_stopping_latency() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    sim.run_until_done();
    assert_eq!(sim.ctl.status().stop_cause, StopCause::Target as i32);
    let seq: Vec<PourState> = sim.states.iter().map(|s| s.1).collect();
    assert_eq!(
        seq,
        [
            PourState::Armed,
            PourState::Pouring,
            PourState::Stopping,
            PourState::Settling,
            PourState::Done
        ]
    );
    // First pour: default latency 400 ms, true 300 ms -> ends ~0.6 mm high.
    let final_h = sim.ctl.status().final_h_air_mm;
    assert!((final_h - 40.0).abs() < 1.5, "final {final_h}");
    let measured = sim.ctl.stop_latency_ns();
    assert!(
        (measured - 300 * MS).abs() <= 2 * HOP,
        "measured {measured}"
    );
    // Second pour uses the measured latency and lands closer.
    sim.states.clear();
    sim.start(mm(40.0));
    sim.run_until_done();
    let second = sim.ctl.status().final_h_air_mm;
    assert!((second - 40.0).abs() < 0.5, "second {second}");
    assert_eq!(sim.ctl.status().pour_id, 2);
}

#[test]
fn a_surer_stop_rule_stops_later_by_its_quantile_of_the_sigma() {
    let final_at = |p: f32| {
        let mut sim = Sim::new();
        sim.ctl = Controller::new(
            ControllerConfig {
                stop_probability: p,
                ..ControllerConfig::default()
            },
            Some(cylinder()),
        );
        sim.sigma = 2.0;
        sim.start(mm(40.0));
        sim.run_until_done();
        sim.h
    };
    let (median, sure) = (final_at(0.5), final_at(0.95));
    // 1.645 sigma = 3.3 mm fuller, within a hop's fall (6 mm/s).
    let fuller = median - sure;
    assert!((3.0..3.8).contains(&fuller), "0.5: {median}, 0.95: {sure}");
}

#[test]
fn a_pour_started_without_ft_runs_and_one_that_loses_it_faults() {
    // Unplugged before the start: the pour runs on the other senses.
    let mut sim = Sim::new();
    sim.ft = false;
    sim.start(mm(40.0));
    sim.run_until_done();
    assert_eq!(sim.ctl.status().stop_cause, StopCause::Target as i32);
    // Lost while pouring: a stall, stopped within a tick or two.
    let mut sim = Sim::new();
    for _ in 0..5 {
        sim.hop(0.0);
    }
    sim.start(mm(40.0));
    for _ in 0..100 {
        sim.hop(0.0);
    }
    sim.ft = false;
    let lost = sim.now;
    for _ in 0..20 {
        sim.hop(0.0);
    }
    assert_eq!(sim.ctl.state(), PourState::Fault);
    assert!(sim.ctl.status().fault_reason.contains("F/T"));
    let stop = sim.stop_at.expect("the robot was stopped");
    assert!(
        stop - lost <= 200 * MS,
        "stopped {} ms after",
        (stop - lost) / MS
    );
}

#[test]
fn an_estimate_too_unsure_to_pour_on_never_stops_and_faults_the_pour() {
    let mut sim = Sim::new();
    sim.scale = false;
    sim.sigma = 40.0;
    sim.start(mm(100.0));
    let started = sim.now;
    for _ in 0..400 {
        sim.hop(0.0);
        if sim.ctl.state() != PourState::Pouring {
            break;
        }
    }
    // It fell past 100 mm at once, but a guess that unsure is no stop.
    assert_eq!(sim.ctl.state(), PourState::Fault, "{:?}", sim.states);
    assert_ne!(sim.ctl.status().stop_cause, StopCause::Target as i32);
    assert!(sim.ctl.status().fault_reason.contains("unsure"));
    let after = (sim.stop_at.unwrap() - started) / MS;
    assert!((3000..3400).contains(&after), "faulted after {after} ms");
}

#[test]
fn one_wild_estimate_does_not_stop_the_pour() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    for _ in 0..40 {
        sim.hop(0.0);
    }
    // Three hops of nonsense far below the target.
    for _ in 0..3 {
        sim.hop(-60.0);
    }
    assert_eq!(sim.ctl.state(), PourState::Pouring);
    sim.run_until_done();
    assert!((sim.ctl.status().final_h_air_mm - 40.0).abs() < 1.5);
}

#[test]
fn heartbeats_come_at_least_every_50_ms_while_pouring() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    sim.run_until_done();
    let beats: Vec<i64> = sim
        .robot
        .iter()
        .filter(|(_, k)| matches!(k, CommandKind::Heartbeat | CommandKind::Start))
        .map(|(t, _)| *t)
        .collect();
    let stop = sim.stop_at.unwrap();
    let before_stop: Vec<i64> = beats.iter().copied().filter(|t| *t <= stop).collect();
    assert!(before_stop.len() > 50);
    assert!(before_stop.windows(2).all(|w| w[1] - w[0] <= 50 * MS));
}

#[test]
fn a_sensor_stall_stops_the_robot_within_50_ms() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    for _ in 0..30 {
        sim.hop(0.0);
    }
    let silent_from = sim.now;
    sim.sensors = false;
    for _ in 0..20 {
        sim.hop(0.0);
    }
    assert_eq!(sim.ctl.state(), PourState::Fault);
    assert!(sim.ctl.status().fault_reason.contains("stalled"));
    let stop = sim.stop_at.expect("a stop was sent");
    assert!(
        stop - silent_from <= 150 * MS + 50 * MS,
        "{} ms",
        (stop - silent_from) / MS
    );
    // A fault ends with a new target.
    let mut a = Vec::new();
    assert_eq!(sim.ctl.set_target(mm(50.0), sim.now, &mut a), Ok(50.0));
}

#[test]
fn a_pour_that_never_reaches_its_target_is_stopped_at_the_time_limit() {
    let mut sim = Sim::new();
    // An estimate stuck 100 mm above the truth never reaches the target;
    // no scale, so no overfill guard.
    sim.scale = false;
    sim.rate = 0.5;
    sim.start(mm(40.0));
    let started = sim.now;
    let limit = ControllerConfig::default().max_pour_ns;
    while sim.ctl.state() == PourState::Pouring && sim.now - started < 2 * limit {
        sim.hop(100.0);
    }
    assert_eq!(sim.ctl.state(), PourState::Fault);
    assert!(sim.ctl.status().fault_reason.contains("not reached"));
    assert_eq!(sim.ctl.status().stop_cause, StopCause::Fault as i32);
    let stop = sim.stop_at.expect("a stop was sent");
    assert!(
        (stop - started - limit).abs() <= 20 * MS,
        "{} ms",
        (stop - started) / MS
    );
}

#[test]
fn the_scale_stops_a_pour_whose_estimate_lags_once_the_target_volume_arrived() {
    let mut sim = Sim::new();
    // The estimate reads 45 mm high, so the stop rule would fire only after
    // the cylinder overflowed (110 mm of air -> 0 at 6 mm/s: 18 s).
    sim.start(mm(40.0));
    let target_ml = 80.0 * CYLINDER_ML_PER_MM;
    let cfg = ControllerConfig::default();
    let limit = target_ml * (1.0 + cfg.overfill_margin_frac) + cfg.overfill_margin_ml;
    while sim.stop_at.is_none() {
        sim.hop(45.0);
        assert!(sim.h > 0.0, "overflowed");
    }
    let arrived = (110.0 - sim.h) * CYLINDER_ML_PER_MM;
    assert!(
        arrived >= limit && arrived < limit + 6.0 * 0.016 * CYLINDER_ML_PER_MM,
        "stopped at {arrived} ml, limit {limit} ml"
    );
    assert_eq!(sim.ctl.status().stop_cause, StopCause::OverfillGuard as i32);
    sim.run_until_done();
    // Never early: the cylinder started with 10 mm of liquid, so it is
    // past its 80 mm target by those 10 mm and the margins.
    assert!(sim.h < 40.0 - 10.0, "air column {}", sim.h);
}

#[test]
fn an_operator_stop_says_so() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    for _ in 0..100 {
        sim.hop(0.0);
    }
    let mut a = Vec::new();
    sim.ctl.command(CommandKind::Stop, sim.now, &mut a).unwrap();
    sim.apply(a);
    sim.run_until_done();
    assert_eq!(sim.ctl.status().stop_cause, StopCause::Operator as i32);
    // The next pour starts without a cause.
    sim.start(mm(40.0));
    assert_eq!(sim.ctl.status().stop_cause, StopCause::Unspecified as i32);
}

#[test]
fn targets_are_validated_against_the_container() {
    let mut ctl = Controller::new(ControllerConfig::default(), Some(cylinder()));
    let mut a = Vec::new();
    let now = 0;
    assert!(matches!(
        ctl.set_target(mm(130.0), now, &mut a),
        Err(TargetError::OutsideContainer { .. })
    ));
    assert!(matches!(
        ctl.set_target(mm(f32::NAN), now, &mut a),
        Err(TargetError::NotFinite(_))
    ));
    assert!(matches!(
        ctl.set_target(mm(-3.0), now, &mut a),
        Err(TargetError::NotFinite(_))
    ));
    assert_eq!(
        ctl.set_target(Target { value: None }, now, &mut a),
        Err(TargetError::Missing)
    );
    assert!(matches!(
        ctl.set_target(ml(900.0), now, &mut a),
        Err(TargetError::OutsideVolume { .. })
    ));
    // Half of a 603 ml cylinder 120 mm tall: 60 mm of air.
    let half = (std::f64::consts::PI * 1600.0 * 120.0 / 2000.0) as f32;
    let got = ctl.set_target(ml(half), now, &mut a).unwrap();
    assert!((got - 60.0).abs() < 0.01, "{got}");
    assert_eq!(ctl.state(), PourState::Armed);
    ctl.command(CommandKind::Start, now, &mut a).unwrap();
    assert_eq!(
        ctl.set_target(mm(30.0), now, &mut a),
        Err(TargetError::Busy(PourState::Pouring))
    );
    // Without a shape, ml cannot be converted.
    let mut blind = Controller::new(ControllerConfig::default(), None);
    assert_eq!(
        blind.set_target(ml(100.0), now, &mut a),
        Err(TargetError::UnknownContainer)
    );
    assert_eq!(blind.set_target(mm(100.0), now, &mut a), Ok(100.0));
}

#[test]
fn a_start_out_of_turn_is_refused_and_abort_stops_the_robot() {
    let mut ctl = Controller::new(ControllerConfig::default(), Some(cylinder()));
    let mut a = Vec::new();
    assert_eq!(
        ctl.command(CommandKind::Start, 0, &mut a),
        Err(CommandError::NotArmed(PourState::Idle))
    );
    ctl.set_target(mm(50.0), 0, &mut a).unwrap();
    ctl.command(CommandKind::Start, 0, &mut a).unwrap();
    a.clear();
    ctl.command(CommandKind::Abort, 10 * MS, &mut a).unwrap();
    assert_eq!(ctl.state(), PourState::Aborted);
    assert!(a.contains(&Action::Robot(CommandKind::Abort)));
    assert!(a.contains(&Action::PourEnded));
    assert_eq!(
        ctl.command(CommandKind::Heartbeat, 0, &mut a),
        Err(CommandError::Unsupported(CommandKind::Heartbeat))
    );
}

#[test]
fn a_pour_left_by_a_dead_worker_is_recorded_as_aborted_and_ids_go_on() {
    use pour_proto::v1::PourStatus;
    let mut ctl = Controller::new(ControllerConfig::default(), Some(cylinder()));
    let mut actions = Vec::new();
    let previous = PourStatus {
        state: PourState::Pouring as i32,
        target: Some(mm(40.0)),
        target_h_air_mm: 40.0,
        pour_id: 7,
        pour_started_ns: 5_000 * MS,
        worker: "w-b".into(),
        ..PourStatus::default()
    };
    ctl.adopt(&previous, 9_000 * MS, &mut actions);
    assert_eq!(ctl.state(), PourState::Aborted);
    let st = ctl.status();
    assert_eq!((st.pour_id, st.pour_started_ns), (7, 5_000 * MS));
    assert!(st.fault_reason.contains("w-b") && st.fault_reason.contains("deadman"));
    assert!(actions.contains(&Action::Robot(CommandKind::Abort)));
    assert!(actions.contains(&Action::PourEnded));
    // The next pour on this worker continues the cell's numbering.
    ctl.set_target(mm(50.0), 10_000 * MS, &mut actions).unwrap();
    ctl.command(CommandKind::Start, 10_000 * MS, &mut actions)
        .unwrap();
    assert_eq!(ctl.status().pour_id, 8);

    // An idle or finished cell is taken without a record; an armed target stays armed.
    for (state, after) in [
        (PourState::Done, PourState::Idle),
        (PourState::Armed, PourState::Armed),
    ] {
        let mut ctl = Controller::new(ControllerConfig::default(), Some(cylinder()));
        let mut actions = Vec::new();
        let previous = PourStatus {
            state: state as i32,
            target: Some(mm(40.0)),
            pour_id: 3,
            ..PourStatus::default()
        };
        ctl.adopt(&previous, 0, &mut actions);
        assert_eq!(ctl.state(), after);
        assert!(!actions.contains(&Action::PourEnded));
    }
}

#[test]
fn no_heartbeat_follows_a_stop_and_the_stop_repeats_until_the_robot_reports_still() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    while sim.stop_at.is_none() {
        sim.hop(0.0);
    }
    let stop = sim.stop_at.unwrap();
    for _ in 0..20 {
        sim.hop(0.0);
    }
    // A report that the arm still moves changes nothing.
    sim.ctl.robot_reported(true, sim.now);
    let after: Vec<i64> = sim
        .robot
        .iter()
        .filter(|(t, _)| *t >= stop)
        .inspect(|(_, k)| assert_eq!(*k, CommandKind::Stop, "only stops after the stop"))
        .map(|(t, _)| *t)
        .collect();
    assert!(after.len() >= 6, "{after:?}");
    assert!(
        after.windows(2).all(|w| w[1] - w[0] <= 52 * MS),
        "{after:?}"
    );
    assert!(sim.ctl.halt_pending());
    // The bridge reports the arm still: the repetition ends.
    sim.ctl.robot_reported(false, sim.now);
    let sent = sim.robot.len();
    for _ in 0..20 {
        sim.hop(0.0);
    }
    assert_eq!(sim.robot.len(), sent, "{:?}", &sim.robot[sent..]);
}

#[test]
fn a_stop_to_a_bridge_that_never_reports_is_repeated_for_a_bounded_time() {
    let cfg = ControllerConfig::default();
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    while sim.stop_at.is_none() {
        sim.hop(0.0);
    }
    let stop = sim.stop_at.unwrap();
    sim.run_until_done();
    for _ in 0..(cfg.stop_repeat_for_ns / HOP + 20) {
        sim.hop(0.0);
    }
    let last = sim.robot.last().unwrap().0;
    assert!(
        last - stop <= cfg.stop_repeat_for_ns + 50 * MS,
        "{} ms",
        (last - stop) / MS
    );
    assert!(!sim.ctl.halt_pending());
}

#[test]
fn an_operators_stop_and_abort_reach_the_robot_in_every_state() {
    let mut sim = Sim::new();
    let check = |sim: &mut Sim, kind: CommandKind| {
        let before = sim.ctl.state();
        let mut a = Vec::new();
        assert_eq!(
            sim.ctl.command(kind, sim.now, &mut a),
            Ok(()),
            "{kind:?} in {before:?}"
        );
        assert!(
            a.contains(&Action::Robot(kind)),
            "{kind:?} in {before:?}: {a:?}"
        );
        sim.apply(a);
    };
    // Idle, twice each: idempotent.
    for kind in [
        CommandKind::Stop,
        CommandKind::Abort,
        CommandKind::Stop,
        CommandKind::Abort,
    ] {
        check(&mut sim, kind);
        assert_eq!(sim.ctl.state(), PourState::Idle);
    }
    // Armed: a stop keeps the target armed.
    let mut a = Vec::new();
    sim.ctl.set_target(mm(40.0), sim.now, &mut a).unwrap();
    check(&mut sim, CommandKind::Stop);
    assert_eq!(sim.ctl.state(), PourState::Armed);
    // Pouring, then Stopping: stop again, then abort.
    sim.ctl
        .command(CommandKind::Start, sim.now, &mut a)
        .unwrap();
    sim.hop(0.0);
    check(&mut sim, CommandKind::Stop);
    assert_eq!(sim.ctl.state(), PourState::Stopping);
    check(&mut sim, CommandKind::Stop);
    check(&mut sim, CommandKind::Abort);
    assert_eq!(sim.ctl.state(), PourState::Aborted);
    // Aborted, and Done after a pour.
    check(&mut sim, CommandKind::Abort);
    check(&mut sim, CommandKind::Stop);
    sim.start(mm(40.0));
    sim.run_until_done();
    check(&mut sim, CommandKind::Stop);
    check(&mut sim, CommandKind::Abort);
    assert_eq!(sim.ctl.state(), PourState::Done);
}

#[test]
fn a_model_that_answers_nan_faults_the_pour_within_200_ms() {
    let mut sim = Sim::new();
    sim.start(mm(40.0));
    for _ in 0..60 {
        sim.hop(0.0);
    }
    let failed_at = sim.now;
    while sim.ctl.state() == PourState::Pouring && sim.now - failed_at < 1_000 * MS {
        sim.hop(f32::NAN);
    }
    assert_eq!(sim.ctl.state(), PourState::Fault);
    assert!(
        sim.ctl.status().fault_reason.contains("model failed"),
        "{}",
        sim.ctl.status().fault_reason
    );
    let stop = sim.stop_at.expect("a stop was sent");
    assert!(
        stop - failed_at <= 200 * MS + HOP,
        "{} ms",
        (stop - failed_at) / MS
    );
}
