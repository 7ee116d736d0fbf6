//! What the gateway knows of every cell, built only from what it hears on
//! Zenoh (estimates, status, profiles, ground truth, cell info, liveliness).
//! Sans-IO: updates and the time come in as arguments; JSON views come out.

use std::collections::{BTreeMap, BTreeSet};

use pour_proto::keys::CellId;
use pour_proto::v1::{
    CellInfo, ContainerProfile, ContainerSpec, GroundTruth, HeightEstimate, PourState, PourStatus,
};
use serde::Serialize;
use utoipa::ToSchema;

use crate::course::{Course, Point};
use crate::reading::{Reading, STALE_ESTIMATE_NS, reading};

/// A cell not heard from for this long is shown as stale.
pub const STALE_NS: i64 = 2_000_000_000;
/// A cell of which nothing at all was heard for this long is forgotten.
pub const EXPIRE_NS: i64 = 600_000_000_000;
/// The most cells the view keeps: a new one beyond them is not shown
/// (statuses on invented cell ids cannot fill the gateway's memory).
pub const MAX_CELLS: usize = 4096;
/// Values of a card's sparkline.
const SPARK_POINTS: usize = 24;

/// One thing heard about a cell.
#[derive(Debug, Clone)]
pub enum Update {
    Estimate(HeightEstimate),
    Status(PourStatus),
    Profile(ContainerProfile),
    Truth(GroundTruth),
    Info(CellInfo),
    /// An agent's liveliness token appeared or went away.
    Agent {
        agent: String,
        present: bool,
    },
}

#[derive(Debug, Clone, Default)]
struct CellState {
    info: Option<CellInfo>,
    estimate: Option<HeightEstimate>,
    status: Option<PourStatus>,
    profile: Option<ContainerProfile>,
    truth: Option<GroundTruth>,
    agents: BTreeSet<String>,
    last_seen_ns: i64,
    /// When anything (the service's status included) was last heard.
    heard_ns: i64,
    /// The container an operator chose (named in the service's status), when
    /// it differs from the one the cell's info describes.
    chosen: Option<ContainerSpec>,
    /// When the newest estimate arrived.
    estimate_heard_ns: i64,
    /// The current (or last) pour so far.
    course: Course,
    /// "pour N: why" of the newest pour that faulted or was aborted.
    last_fault: Option<String>,
}

impl CellState {
    fn container(&self) -> Option<&ContainerSpec> {
        self.chosen
            .as_ref()
            .or_else(|| self.info.as_ref().and_then(|i| i.container.as_ref()))
    }

    /// Follows the service's `container_id`: the catalogue's spec when it
    /// names another container than the info (unknown ids keep the info's).
    fn follow_container(&mut self, id: &str) {
        let described = self.info.as_ref().and_then(|i| i.container.as_ref());
        if id.is_empty() || described.is_some_and(|k| k.id == id) {
            self.chosen = None;
        } else if self.chosen.as_ref().is_none_or(|k| k.id != id) {
            self.chosen = crate::catalogue::spec(id);
        }
    }
}

/// Health of a cell as the operator sees it.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct Health {
    /// Agents holding a liveliness token for the cell.
    pub agents: Vec<String>,
    /// Some input was missing or lost in the newest estimate.
    pub degraded: bool,
    /// Nothing heard from the cell (estimates of its sensors, truth, its
    /// agents' tokens) for 2 s; service statuses alone do not count.
    pub stale: bool,
    /// Milliseconds since the cell was last heard from.
    pub last_seen_ms: Option<i64>,
    /// The newest fault or abort of the cell: its pour and why.
    pub last_fault: Option<String>,
}

/// A cell on the overview.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct CellSummary {
    /// `site/cell`.
    pub id: String,
    pub site: String,
    pub cell: String,
    /// Pour state (`Idle`, `Armed`, `Pouring`, ...); `Unknown` before any status.
    pub state: String,
    pub container_id: Option<String>,
    pub container_name: Option<String>,
    pub container_height_mm: Option<f32>,
    pub target_h_air_mm: Option<f32>,
    /// Smoothed estimate of the air column, mm.
    pub h_air_mm: Option<f32>,
    /// Raw model output, mm.
    pub h_air_raw_mm: Option<f32>,
    /// One standard deviation of `h_air_mm`, mm; absent while the estimate
    /// is a guess (before the flow is established).
    pub sigma_mm: Option<f32>,
    /// The scale contradicted the model, which is not listened to for now.
    pub model_outvoted: bool,
    /// The air column's first resonance, Hz, while the tracker follows one.
    pub resonance_hz: Option<f32>,
    pub liquid_height_mm: Option<f32>,
    pub volume_ml: Option<f32>,
    /// Liquid height over container height, 0-1.
    pub fill: Option<f32>,
    /// What the air-column estimate may be shown as: a height only when
    /// the flow is established and it lies within the container.
    pub reading: Reading,
    /// No estimate for a second: the values shown are old.
    pub stale_estimate: bool,
    /// Milliseconds since the newest estimate arrived.
    pub estimate_age_ms: Option<i64>,
    pub dh_air_dt_mm_s: Option<f32>,
    /// Simulator ground truth, where the cell is simulated.
    pub true_h_air_mm: Option<f32>,
    /// Acquisition-to-publication latency of the newest estimate, ms.
    pub latency_ms: Option<f32>,
    pub estimate_time_ns: Option<i64>,
    pub fault_reason: Option<String>,
    /// Why the current or last pour was stopped: `target`, `operator`,
    /// `overfill guard` (the scale weighed the target's volume first) or
    /// `fault`; absent before a stop.
    pub stop_cause: Option<String>,
    /// What pours have taught of the container's end correction.
    pub end_correction: Option<EndCorrectionView>,
    pub health: Health,
    /// The current (or last) pour's established estimate, mm, at most
    /// 25 values from its start: the card's sparkline.
    pub spark: Vec<f32>,
}

/// A container's end correction as pours taught it (the service's
/// calibration; reset with `DELETE /api/containers/{id}/calibration`).
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct EndCorrectionView {
    pub container_id: String,
    /// In rim radii (an open rim's 0.6 until pours say otherwise); 0 when
    /// the container's rim is not known.
    pub beta: f32,
    /// The resonance's air column less the true one, mm, and its sigma.
    pub offset_mm: f32,
    pub std_mm: f32,
    pub pours: u32,
}

/// A reconstructed container profile.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct ProfileView {
    pub pour_id: u64,
    pub final_profile: bool,
    /// Ascending powers of h: r(h) = c0 + c1 h + c2 h^2 (mm).
    pub coefficients: Vec<f64>,
    /// (height mm, radius mm) points kept by the fit.
    pub points: Vec<[f32; 2]>,
    pub valid_from_mm: f32,
    pub valid_to_mm: f32,
    pub residual_rms_mm: f32,
    pub mean_radius_error_mm: Option<f32>,
}

/// Everything about one cell.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct CellDetail {
    #[serde(flatten)]
    pub summary: CellSummary,
    pub liquid: Option<String>,
    pub simulated: Option<bool>,
    pub has_scale: Option<bool>,
    pub description: Option<String>,
    /// The container's true profile, (height mm, radius mm), when known.
    pub container_profile: Vec<[f32; 2]>,
    pub container_volume_ml: Option<f32>,
    pub pour_id: Option<u64>,
    pub stop_latency_ms: Option<f32>,
    pub final_h_air_mm: Option<f32>,
    pub profile: Option<ProfileView>,
}

fn state_name(s: &PourStatus) -> String {
    PourState::try_from(s.state)
        .map(|p| format!("{p:?}").trim_start_matches("PourState").to_owned())
        .unwrap_or_else(|_| "Unknown".into())
}

/// Every cell the gateway has heard of.
#[derive(Debug, Clone, Default)]
pub struct View {
    cells: BTreeMap<CellId, CellState>,
}

impl View {
    pub fn apply(&mut self, cell: &CellId, update: Update, now_ns: i64) {
        if !self.cells.contains_key(cell) && self.cells.len() >= MAX_CELLS {
            self.cells.retain(|_, c| now_ns - c.heard_ns <= EXPIRE_NS);
            if self.cells.len() >= MAX_CELLS {
                return;
            }
        }
        let c = self.cells.entry(cell.clone()).or_default();
        c.heard_ns = now_ns;
        let from_cell = matches!(
            update,
            Update::Estimate(_)
                | Update::Truth(_)
                | Update::Info(_)
                | Update::Agent { present: true, .. }
        );
        match update {
            Update::Estimate(e) => {
                c.course.estimate(&e, now_ns);
                c.estimate = Some(e);
                c.estimate_heard_ns = now_ns;
            }
            Update::Status(s) => {
                c.follow_container(&s.container_id);
                c.course.status(&s, now_ns);
                if matches!(
                    PourState::try_from(s.state),
                    Ok(PourState::Fault | PourState::Aborted)
                ) {
                    c.last_fault = Some(format!("pour {}: {}", s.pour_id, s.fault_reason));
                }
                c.status = Some(s);
            }
            Update::Profile(p) => c.profile = Some(p),
            Update::Truth(t) => {
                c.course.truth(&t);
                c.truth = Some(t);
            }
            Update::Info(i) => {
                c.info = Some(i);
                if let Some(id) = c.status.as_ref().map(|s| s.container_id.clone()) {
                    c.follow_container(&id);
                }
            }
            Update::Agent { agent, present } => {
                if present {
                    c.agents.insert(agent);
                } else {
                    c.agents.remove(&agent);
                }
            }
        }
        // Only what comes from the cell's own sensors and agents says it is
        // alive: the service goes on publishing the status of a cell that
        // has gone silent (a cut link), and that must not look live.
        if from_cell {
            c.last_seen_ns = now_ns;
        }
    }

    /// Every cell's newest pour status, for the alarms.
    pub fn statuses(&self) -> impl Iterator<Item = (&CellId, &PourStatus)> {
        self.cells
            .iter()
            .filter_map(|(id, c)| Some((id, c.status.as_ref()?)))
    }

    pub fn contains(&self, cell: &CellId) -> bool {
        self.cells.contains_key(cell)
    }

    /// Whether the cell's description has arrived (to ask for it otherwise).
    pub fn has_info(&self, cell: &CellId) -> bool {
        self.cells.get(cell).is_some_and(|c| c.info.is_some())
    }

    pub fn ids(&self) -> impl Iterator<Item = &CellId> {
        self.cells.keys()
    }

    pub fn summary(&self, cell: &CellId, now_ns: i64) -> Option<CellSummary> {
        let c = self.cells.get(cell)?;
        let container = c.container();
        let e = c.estimate.as_ref();
        let height = container.map(|k| k.height_mm).filter(|h| *h > 0.0);
        let liquid = e.map(|e| e.liquid_height_mm).filter(|_| height.is_some());
        Some(CellSummary {
            id: cell.to_string(),
            site: cell.site().to_owned(),
            cell: cell.cell().to_owned(),
            state: c.status.as_ref().map_or("Unknown".into(), state_name),
            container_id: container.map(|k| k.id.clone()),
            container_name: container.map(|k| k.name.clone()),
            container_height_mm: height,
            target_h_air_mm: c
                .status
                .as_ref()
                .filter(|s| s.target.as_ref().and_then(|t| t.value.as_ref()).is_some())
                .map(|s| s.target_h_air_mm),
            h_air_mm: e.map(|e| e.h_air_smoothed_mm),
            h_air_raw_mm: e.map(|e| e.h_air_mm),
            sigma_mm: e.map(|e| e.sigma_mm).filter(|s| *s > 0.0),
            model_outvoted: e.is_some_and(|e| e.model_outvoted),
            resonance_hz: e.map(|e| e.resonance_hz).filter(|f| *f > 0.0),
            liquid_height_mm: liquid,
            volume_ml: e.and_then(|e| e.volume_ml),
            fill: liquid.zip(height).map(|(l, h)| (l / h).clamp(0.0, 1.0)),
            reading: reading(
                e,
                c.status
                    .as_ref()
                    .and_then(|s| PourState::try_from(s.state).ok()),
                height,
            ),
            stale_estimate: e.is_some() && now_ns - c.estimate_heard_ns > STALE_ESTIMATE_NS,
            estimate_age_ms: e.map(|_| (now_ns - c.estimate_heard_ns) / 1_000_000),
            dh_air_dt_mm_s: e.map(|e| e.dh_air_dt_mm_s),
            true_h_air_mm: c.truth.as_ref().map(|t| t.h_air_mm),
            latency_ms: e.map(|e| (e.published_time_ns - e.acquisition_time_ns) as f32 / 1e6),
            estimate_time_ns: e.map(|e| e.acquisition_time_ns),
            fault_reason: c
                .status
                .as_ref()
                .map(|s| s.fault_reason.clone())
                .filter(|r| !r.is_empty()),
            stop_cause: c
                .status
                .as_ref()
                .and_then(|s| s.stop_cause_label())
                .map(str::to_owned),
            end_correction: c
                .status
                .as_ref()
                .and_then(|s| s.end_correction.as_ref())
                .map(|e| EndCorrectionView {
                    container_id: e.container_id.clone(),
                    beta: e.beta,
                    offset_mm: e.offset_mm,
                    std_mm: e.std_mm,
                    pours: e.pours,
                }),
            health: Health {
                agents: c.agents.iter().cloned().collect(),
                degraded: e.is_some_and(|e| e.degraded),
                stale: now_ns - c.last_seen_ns > STALE_NS,
                last_seen_ms: Some((now_ns - c.last_seen_ns) / 1_000_000),
                last_fault: c.last_fault.clone(),
            },
            spark: c.course.spark(SPARK_POINTS),
        })
    }

    /// The course of the cell's current (or last) pour: its id and points.
    pub fn course(&self, cell: &CellId) -> Option<(Option<u64>, Vec<Point>)> {
        let c = self.cells.get(cell)?;
        Some((c.course.pour_id(), c.course.points()))
    }

    pub fn list(&self, now_ns: i64) -> Vec<CellSummary> {
        self.cells
            .keys()
            .filter_map(|id| self.summary(id, now_ns))
            .collect()
    }

    pub fn detail(&self, cell: &CellId, now_ns: i64) -> Option<CellDetail> {
        let summary = self.summary(cell, now_ns)?;
        let c = self.cells.get(cell)?;
        let info = c.info.as_ref();
        let container = c.container();
        Some(CellDetail {
            summary,
            liquid: info.map(|i| i.liquid.clone()),
            simulated: info.map(|i| i.simulated),
            has_scale: info.map(|i| i.has_scale),
            description: info.map(|i| i.description.clone()),
            container_profile: container
                .map(|k| {
                    k.profile
                        .iter()
                        .map(|p| [p.height_mm, p.radius_mm])
                        .collect()
                })
                .unwrap_or_default(),
            container_volume_ml: container.map(|k| k.volume_ml),
            pour_id: c.status.as_ref().map(|s| s.pour_id),
            stop_latency_ms: c.status.as_ref().map(|s| s.stop_latency_ms),
            final_h_air_mm: c
                .status
                .as_ref()
                .filter(|s| s.state == PourState::Done as i32)
                .map(|s| s.final_h_air_mm),
            profile: c.profile.as_ref().map(|p| ProfileView {
                pour_id: p.pour_id,
                final_profile: p.r#final,
                coefficients: p.fit_coefficients.clone(),
                points: p
                    .points
                    .iter()
                    .map(|q| [q.height_mm, q.radius_mm])
                    .collect(),
                valid_from_mm: p.valid_from_mm,
                valid_to_mm: p.valid_to_mm,
                residual_rms_mm: p.residual_rms_mm,
                mean_radius_error_mm: p.mean_radius_error_mm,
            }),
        })
    }
}

/// The gateway's view behind a lock that a panic cannot poison: a handler
/// that panicked while holding it leaves the view as it was, and every other
/// request goes on being served from it.
#[derive(Debug, Default)]
pub struct SharedView(std::sync::Mutex<View>);

impl SharedView {
    pub fn lock(&self) -> std::sync::MutexGuard<'_, View> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::Target;

    fn cell() -> CellId {
        CellId::new("lab", "c1").unwrap()
    }

    #[test]
    fn invented_cells_cannot_grow_the_view_past_its_limit() {
        let mut v = View::default();
        let status = || Update::Status(PourStatus::default());
        for i in 0..MAX_CELLS + 100 {
            let id = CellId::new("lab", &format!("ghost-{i}")).unwrap();
            v.apply(&id, status(), 1);
        }
        assert_eq!(v.ids().count(), MAX_CELLS);
        // Once they have been silent past the expiry, a real cell gets in.
        let real = CellId::new("lab", "c1").unwrap();
        v.apply(&real, status(), 2 + EXPIRE_NS);
        assert!(v.contains(&real));
        assert_eq!(v.ids().count(), 1);
    }

    #[test]
    fn a_panic_while_the_view_is_held_does_not_poison_it() {
        let shared = std::sync::Arc::new(SharedView::default());
        let held = shared.clone();
        let _ = std::thread::spawn(move || {
            let _guard = held.lock();
            panic!("a handler's bug");
        })
        .join();
        assert!(shared.0.is_poisoned());
        assert!(shared.lock().list(0).is_empty());
    }

    #[test]
    fn a_cell_appears_on_first_word_and_fills_in() {
        let mut v = View::default();
        let id = cell();
        v.apply(
            &id,
            Update::Agent {
                agent: "sim".into(),
                present: true,
            },
            0,
        );
        let s = v.summary(&id, 0).unwrap();
        assert_eq!(s.state, "Unknown");
        assert_eq!(s.health.agents, vec!["sim".to_owned()]);
        assert_eq!(s.h_air_mm, None);
        v.apply(
            &id,
            Update::Info(CellInfo {
                container: Some(ContainerSpec {
                    id: "c3".into(),
                    height_mm: 120.0,
                    ..ContainerSpec::default()
                }),
                ..CellInfo::default()
            }),
            1,
        );
        v.apply(
            &id,
            Update::Estimate(HeightEstimate {
                h_air_mm: 41.0,
                h_air_smoothed_mm: 40.0,
                liquid_height_mm: 80.0,
                acquisition_time_ns: 1_000_000,
                published_time_ns: 3_500_000,
                ..HeightEstimate::default()
            }),
            2,
        );
        v.apply(
            &id,
            Update::Status(PourStatus {
                state: PourState::Pouring as i32,
                target: Some(Target::h_air_mm(30.0)),
                target_h_air_mm: 30.0,
                ..PourStatus::default()
            }),
            3,
        );
        let s = v.summary(&id, 3).unwrap();
        assert_eq!(s.state, "Pouring");
        assert_eq!((s.h_air_mm, s.h_air_raw_mm), (Some(40.0), Some(41.0)));
        assert_eq!(s.target_h_air_mm, Some(30.0));
        assert!((s.fill.unwrap() - 80.0 / 120.0).abs() < 1e-6);
        assert_eq!(s.latency_ms, Some(2.5));
        assert!(!s.health.stale);
        assert!(v.summary(&id, 3 + STALE_NS + 1).unwrap().health.stale);
        // The service's statuses alone do not keep a silent cell live.
        v.apply(&id, Update::Status(PourStatus::default()), 3 + STALE_NS);
        assert!(v.summary(&id, 3 + STALE_NS + 1).unwrap().health.stale);
        v.apply(
            &id,
            Update::Agent {
                agent: "sim".into(),
                present: false,
            },
            4,
        );
        assert!(v.summary(&id, 4).unwrap().health.agents.is_empty());
        assert_eq!(
            v.detail(&id, 4).unwrap().summary.container_id.as_deref(),
            Some("c3")
        );
    }

    #[test]
    fn the_container_follows_the_services_choice() {
        let mut v = View::default();
        let id = cell();
        let info = CellInfo {
            container: crate::catalogue::spec("c1"),
            ..CellInfo::default()
        };
        v.apply(&id, Update::Info(info), 0);
        let status = |container: &str| {
            Update::Status(PourStatus {
                state: PourState::Idle as i32,
                container_id: container.into(),
                ..PourStatus::default()
            })
        };
        v.apply(&id, status("c5"), 1);
        let d = v.detail(&id, 1).unwrap();
        assert_eq!(d.summary.container_id.as_deref(), Some("c5"));
        let c5 = crate::catalogue::spec("c5").unwrap();
        assert_eq!(d.summary.container_height_mm, Some(c5.height_mm));
        assert_eq!(d.container_profile.len(), c5.profile.len());
        // An id outside the catalogue cannot be drawn: the info's stays.
        v.apply(&id, status("mug"), 2);
        let s = v.summary(&id, 2).unwrap();
        assert_eq!(s.container_id.as_deref(), Some("c1"));
        v.apply(&id, status("c1"), 3);
        assert_eq!(
            v.summary(&id, 3).unwrap().container_id.as_deref(),
            Some("c1")
        );
    }
}
