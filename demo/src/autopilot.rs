//! The demo's operator, sans-IO: it watches each simulated cell's status
//! and ground truth, sets a new target (and starts) once the cell is at rest
//! with an emptied container, and reports every pour that ends: target, the
//! air column the simulator says was reached, and the error.
//!
//! It only drives cells whose container it knows (a built-in, for the
//! feasible targets) and that publish ground truth (simulated cells): a real
//! cell is left to its operators.

use std::collections::BTreeMap;
use std::fmt;

use pour_proto::keys::CellId;
use pour_proto::v1::{GroundTruth, PourState, PourStatus};
use pour_sim::container::Container;

/// Fill fractions the targets cycle through (air column = height x (1 - f)),
/// each cell starting at its own place in the cycle.
const FILLS: [f64; 5] = [0.5, 0.7, 0.6, 0.4, 0.65];
/// Targets stay where the model is at its best (docs: 30-90 mm).
const TARGET_RANGE_MM: (f64, f64) = (25.0, 80.0);
/// A target at least this far below the current air column.
const MIN_POUR_MM: f64 = 15.0;
/// A request not answered by a status change within this is asked again.
const RETRY_NS: i64 = 3_000_000_000;

/// How the autopilot behaves.
#[derive(Debug, Clone, Copy)]
pub struct AutopilotConfig {
    /// A cell rests this long, empty and upright, before its next pour.
    pub rest_ns: i64,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            rest_ns: 2_000_000_000,
        }
    }
}

/// A pour that ended, as the terminal line reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct FinishedPour {
    pub cell: CellId,
    pub pour_id: u64,
    pub container: String,
    pub outcome: PourState,
    pub target_h_air_mm: f32,
    /// The service's final estimate (Done only).
    pub estimate_h_air_mm: Option<f32>,
    /// The simulator's air column when the pour ended.
    pub true_h_air_mm: Option<f32>,
    pub duration_s: f32,
    pub reason: String,
}

impl FinishedPour {
    /// Reached minus target, mm (positive: stopped short, too little liquid).
    pub fn error_mm(&self) -> Option<f32> {
        self.true_h_air_mm.map(|t| t - self.target_h_air_mm)
    }
}

impl fmt::Display for FinishedPour {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let outcome = format!("{:?}", self.outcome).to_lowercase();
        write!(
            f,
            "{:<10} {:<22} {:<8} target {:5.1} mm",
            self.cell.to_string(),
            self.container,
            outcome,
            self.target_h_air_mm
        )?;
        if let Some(t) = self.true_h_air_mm {
            write!(f, "  reached {t:5.1} mm")?;
        }
        if let Some(e) = self.error_mm() {
            write!(f, "  error {e:+5.1} mm")?;
        }
        if let Some(est) = self.estimate_h_air_mm {
            write!(f, "  (estimate {est:5.1} mm, {:4.1} s)", self.duration_s)?;
        }
        if !self.reason.is_empty() {
            write!(f, "  {}", self.reason)?;
        }
        Ok(())
    }
}

#[derive(Debug, Default)]
struct Pilot {
    status: Option<PourStatus>,
    truth: Option<GroundTruth>,
    container: Option<Container>,
    /// Pours started by the autopilot so far (the place in the target cycle).
    started: usize,
    /// The container has liquid from an ended pour; wait for the sim to empty it.
    awaiting_empty: bool,
    resting_since_ns: Option<i64>,
    asked_ns: Option<i64>,
    /// The pour last reported, so each is reported once.
    reported: u64,
}

impl Pilot {
    fn active(&self) -> bool {
        self.status.as_ref().is_some_and(|s| {
            matches!(
                PourState::try_from(s.state),
                Ok(PourState::Armed
                    | PourState::Pouring
                    | PourState::Stopping
                    | PourState::Settling)
            )
        })
    }

    /// The next target in the cycle that the container and its current
    /// level allow.
    fn next_target(&self, offset: usize) -> Option<f32> {
        let c = self.container.as_ref()?;
        let now = f64::from(self.truth.as_ref()?.h_air_mm);
        (0..FILLS.len()).find_map(|k| {
            let fill = FILLS[(offset + self.started + k) % FILLS.len()];
            let h = (c.height_mm() * (1.0 - fill)).round();
            let ok = (TARGET_RANGE_MM.0..=TARGET_RANGE_MM.1).contains(&h) && h <= now - MIN_POUR_MM;
            ok.then_some(h as f32)
        })
    }
}

/// Every simulated cell the demo drives.
#[derive(Debug, Default)]
pub struct Autopilot {
    cfg: AutopilotConfig,
    cells: BTreeMap<CellId, Pilot>,
}

impl Autopilot {
    pub fn new(cfg: AutopilotConfig) -> Self {
        Self {
            cfg,
            cells: BTreeMap::new(),
        }
    }

    /// A status from the service; returns the pour it reports as ended.
    pub fn on_status(&mut self, cell: &CellId, status: PourStatus) -> Option<FinishedPour> {
        let p = self.cells.entry(cell.clone()).or_default();
        if p.container
            .as_ref()
            .is_none_or(|c| c.id != status.container_id)
        {
            p.container = Container::builtin_by_name(&status.container_id).ok();
        }
        let state = PourState::try_from(status.state).unwrap_or(PourState::Unspecified);
        let ended = matches!(
            state,
            PourState::Done | PourState::Aborted | PourState::Fault
        );
        let mut finished = None;
        if ended && status.pour_id != 0 && status.pour_id != p.reported {
            p.reported = status.pour_id;
            p.awaiting_empty = true;
            p.resting_since_ns = None;
            let settled = if status.settled_ns > 0 {
                status.settled_ns
            } else {
                status.time_ns
            };
            finished = Some(FinishedPour {
                cell: cell.clone(),
                pour_id: status.pour_id,
                container: p
                    .container
                    .as_ref()
                    .map_or(status.container_id.clone(), |c| c.name.clone()),
                outcome: state,
                target_h_air_mm: status.target_h_air_mm,
                estimate_h_air_mm: (state == PourState::Done).then_some(status.final_h_air_mm),
                true_h_air_mm: p.truth.as_ref().map(|t| t.h_air_mm),
                duration_s: (settled - status.pour_started_ns).max(0) as f32 / 1e9,
                reason: status.fault_reason.clone(),
            });
        }
        if p.status.as_ref().is_none_or(|s| s.state != status.state) {
            // The request (if any) took effect; the next one is a new pour's.
            p.asked_ns = None;
        }
        p.status = Some(status);
        finished
    }

    /// The simulator's ground truth of a cell.
    pub fn on_truth(&mut self, cell: &CellId, truth: GroundTruth) {
        let p = self.cells.entry(cell.clone()).or_default();
        if p.awaiting_empty
            && let Some(last) = &p.truth
            && truth.target_volume_ml + 10.0 < last.target_volume_ml
        {
            // The simulator emptied the target and refilled the bottle.
            p.awaiting_empty = false;
        }
        p.truth = Some(truth);
    }

    /// Targets to send now (air column, mm; to be set with `start`).
    pub fn due(&mut self, now_ns: i64) -> Vec<(CellId, f32)> {
        let rest = self.cfg.rest_ns;
        let mut out = Vec::new();
        for (offset, (id, p)) in self.cells.iter_mut().enumerate() {
            let at_rest = p.truth.as_ref().is_some_and(|t| {
                t.tilt_deg.abs() < 1.0 && t.in_flight_ml == 0.0 && t.flow_ml_s == 0.0
            });
            if p.status.is_none() || p.active() || p.awaiting_empty || !at_rest {
                p.resting_since_ns = None;
                continue;
            }
            let since = *p.resting_since_ns.get_or_insert(now_ns);
            if now_ns - since < rest || p.asked_ns.is_some_and(|t| now_ns - t < RETRY_NS) {
                continue;
            }
            if let Some(h) = p.next_target(offset) {
                p.asked_ns = Some(now_ns);
                p.started += 1;
                out.push((id.clone(), h));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    fn status(state: PourState, pour_id: u64) -> PourStatus {
        PourStatus {
            state: state as i32,
            pour_id,
            container_id: "c1".into(),
            target_h_air_mm: 64.0,
            final_h_air_mm: 63.0,
            pour_started_ns: 10 * S,
            settled_ns: 30 * S,
            ..PourStatus::default()
        }
    }

    fn truth(h_air_mm: f32, volume: f32, tilt: f32) -> GroundTruth {
        GroundTruth {
            h_air_mm,
            target_volume_ml: volume,
            tilt_deg: tilt,
            ..GroundTruth::default()
        }
    }

    #[test]
    fn pours_rest_report_once_and_wait_for_the_empty_container() {
        let mut a = Autopilot::new(AutopilotConfig::default());
        let id = CellId::new("demo", "c1").unwrap();
        assert!(a.on_status(&id, status(PourState::Idle, 0)).is_none());
        a.on_truth(&id, truth(127.0, 0.0, 0.0));
        assert!(a.due(0).is_empty(), "it rests first");
        let due = a.due(2 * S);
        assert_eq!(due.len(), 1);
        // Container 1 is 127 mm high: half full leaves 64 mm of air.
        assert_eq!(due[0], (id.clone(), 64.0));
        assert!(a.due(3 * S).is_empty(), "asked once, not again at once");

        a.on_status(&id, status(PourState::Pouring, 1));
        a.on_truth(&id, truth(90.0, 200.0, 40.0));
        assert!(a.due(10 * S).is_empty());
        a.on_truth(&id, truth(65.5, 240.0, 0.0));
        let f = a
            .on_status(&id, status(PourState::Done, 1))
            .expect("reported");
        assert_eq!((f.error_mm(), f.estimate_h_air_mm), (Some(1.5), Some(63.0)));
        assert_eq!(f.duration_s, 20.0);
        let line = f.to_string();
        assert!(
            line.contains("target  64.0 mm") && line.contains("error  +1.5"),
            "{line}"
        );
        assert!(
            a.on_status(&id, status(PourState::Done, 1)).is_none(),
            "once"
        );

        // Full container: no new pour until the simulator empties it.
        assert!(a.due(40 * S).is_empty() && a.due(45 * S).is_empty());
        a.on_truth(&id, truth(127.0, 0.0, 0.0));
        assert!(a.due(46 * S).is_empty(), "rests again");
        let due = a.due(48 * S);
        assert_eq!(due.len(), 1);
        assert_ne!(due[0].1, 64.0, "the next target in the cycle");
    }

    #[test]
    fn unknown_containers_and_cells_without_truth_are_left_alone() {
        let mut a = Autopilot::new(AutopilotConfig::default());
        let real = CellId::new("demo", "real").unwrap();
        a.on_status(&real, status(PourState::Idle, 0));
        let mug = CellId::new("demo", "mug").unwrap();
        let mut s = status(PourState::Idle, 0);
        s.container_id = "mug".into();
        a.on_status(&mug, s);
        a.on_truth(&mug, truth(90.0, 0.0, 0.0));
        assert!(a.due(0).is_empty() && a.due(10 * S).is_empty());
    }

    #[test]
    fn a_fault_is_reported_with_its_reason() {
        let mut a = Autopilot::new(AutopilotConfig::default());
        let id = CellId::new("demo", "c1").unwrap();
        a.on_truth(&id, truth(80.0, 150.0, 0.0));
        let mut s = status(PourState::Fault, 4);
        s.fault_reason = "audio stalled".into();
        let f = a.on_status(&id, s).unwrap();
        assert_eq!(f.outcome, PourState::Fault);
        assert_eq!(f.estimate_h_air_mm, None);
        assert!(f.to_string().contains("fault") && f.to_string().contains("audio stalled"));
    }
}
