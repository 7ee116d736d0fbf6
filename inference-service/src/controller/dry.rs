//! A pour whose flow stopped before its target: the source bottle ran
//! empty, or its spout is blocked. Sans-IO.
//!
//! Once the flow is established, the mass that reached the target (scale)
//! or, without a scale, left the bottle (F/T) grows for as long as liquid
//! flows. When it has not grown by `dry_mass_g` for `dry_for_ns`, nothing
//! flows any more: the pour is stopped as a fault that says so, instead of tilting an
//! empty bottle until `max_pour_ns`. A pour heard only (no F/T, no scale)
//! has no mass to watch and keeps the time limit.

use super::{Action, Controller, Observation};

/// Where the masses stood when they last grew.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct FlowWatch {
    mark: Option<Mark>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Mark {
    since_ns: i64,
    poured_g: Option<f32>,
    arrived_g: Option<f32>,
}

impl Controller {
    /// While pouring: faults the pour once the flow has stopped on its own.
    /// True when it did.
    pub(super) fn watch_flow(&mut self, obs: &Observation, actions: &mut Vec<Action>) -> bool {
        // The scale weighs the liquid itself; the F/T's mass swings by tens
        // of grams as the arm tilts, so it is watched only without a scale
        // (and not at all when it was unplugged before the pour).
        let arrived_g = obs.arrived_g.filter(|g| g.is_finite());
        let poured_g = obs
            .poured_g
            .filter(|g| g.is_finite() && !self.without_ft && arrived_g.is_none());
        if !obs.flowing || (poured_g.is_none() && arrived_g.is_none()) {
            self.flow_watch = FlowWatch::default();
            return false;
        }
        let now = Mark {
            since_ns: obs.t_ns,
            poured_g,
            arrived_g,
        };
        let Some(mark) = self.flow_watch.mark else {
            self.flow_watch.mark = Some(now);
            return false;
        };
        let min = self.cfg.dry_mass_g;
        let grew = |a: Option<f32>, b: Option<f32>| a.zip(b).is_some_and(|(a, b)| a - b >= min);
        if grew(poured_g, mark.poured_g) || grew(arrived_g, mark.arrived_g) {
            self.flow_watch.mark = Some(now);
            return false;
        }
        if obs.t_ns - mark.since_ns < self.cfg.dry_for_ns {
            return false;
        }
        let s = self.cfg.dry_for_ns as f64 / 1e9;
        let reason = format!(
            "the flow stopped while pouring (under {min:.0} g in {s:.1} s): the source bottle is empty or its spout blocked"
        );
        self.fault(reason, obs.t_ns, actions);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::super::ControllerConfig;
    use super::*;
    use pour_proto::v1::{CommandKind, PourState, Target};

    const MS: i64 = 1_000_000;

    /// A pour started at 0 whose observations every 16 ms carry the
    /// masses `masses(t_ms)` (F/T, scale).
    fn pour(masses: impl Fn(i64) -> (Option<f32>, Option<f32>), for_ms: i64) -> Controller {
        let mut c = Controller::new(ControllerConfig::default(), None);
        let mut actions = Vec::new();
        c.saw_ft(0);
        c.set_target(Target::h_air_mm(10.0), 0, &mut actions)
            .unwrap();
        c.command(CommandKind::Start, 0, &mut actions).unwrap();
        for t_ms in (16..for_ms).step_by(16) {
            let (poured_g, arrived_g) = masses(t_ms);
            let obs = Observation {
                t_ns: t_ms * MS,
                h_air_mm: 100.0,
                h_air_smoothed_mm: 100.0,
                dh_dt_mm_s: -1.0,
                flowing: t_ms > 500,
                poured_g,
                arrived_g,
                loudness: f32::NAN,
                sigma_ahead_mm: 1.0,
            };
            c.saw_ft(t_ms * MS);
            c.saw_audio(t_ms * MS);
            c.observe(obs, &mut actions);
            if c.state() != PourState::Pouring {
                break;
            }
        }
        c
    }

    /// 30 g/s until `dry_ms`, then nothing.
    fn flow(t_ms: i64, dry_ms: i64) -> f32 {
        0.03 * t_ms.min(dry_ms) as f32
    }

    #[test]
    fn a_scale_that_stops_gaining_faults_the_pour_two_seconds_on() {
        let c = pour(|t| (None, Some(flow(t, 4000))), 10_000);
        assert_eq!(c.state(), PourState::Fault);
        assert!(c.status().fault_reason.contains("bottle is empty"));
        // The last 3 g came 100 ms before the end; 2 s of nothing then.
        let at = c.status().stop_sent_ns / MS;
        assert!((5_800..=6_100).contains(&at), "{at} ms");
    }

    #[test]
    fn a_pause_shorter_than_the_window_and_a_heard_only_pour_go_on() {
        // The flow pauses for 1.5 s and comes back.
        let paused = |t: i64| flow(t, 3000) + flow((t - 4500).max(0), 10_000);
        let c = pour(|t| (None, Some(paused(t))), 8_000);
        assert_eq!(c.state(), PourState::Pouring);
        // No mass at all: the sound alone cannot say the bottle is empty.
        let c = pour(|_| (None, None), 8_000);
        assert_eq!(c.state(), PourState::Pouring);
    }

    #[test]
    fn without_a_scale_the_ft_is_watched_and_not_when_unplugged() {
        let c = pour(|t| (Some(flow(t, 4000)), None), 10_000);
        assert_eq!(c.state(), PourState::Fault);
        // Started without F/T: its frozen mass is no evidence.
        let mut cold = pour(|_| (None, None), 16);
        let mut actions = Vec::new();
        cold.command(CommandKind::Abort, 0, &mut actions).unwrap();
        cold.set_target(Target::h_air_mm(10.0), 0, &mut actions)
            .unwrap();
        cold.command(CommandKind::Start, 60_000 * MS, &mut actions)
            .unwrap();
        assert!(cold.without_ft);
        let obs = |t_ms: i64| Observation {
            t_ns: 60_000 * MS + t_ms * MS,
            h_air_mm: 100.0,
            h_air_smoothed_mm: 100.0,
            dh_dt_mm_s: -1.0,
            flowing: true,
            poured_g: Some(5.0),
            arrived_g: None,
            loudness: f32::NAN,
            sigma_ahead_mm: 1.0,
        };
        for t in (16..6_000).step_by(16) {
            assert!(!cold.watch_flow(&obs(t), &mut actions));
        }
    }
}
