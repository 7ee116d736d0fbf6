//! The shell around the book of containers' end corrections
//! ([`crate::cell::Calibrations`]): loaded from the pour log when the
//! service starts, shared by its workers' engines, and served on the site's
//! `calibrations` queryable, where an operator (through the gateway) reads
//! it or resets a container.

use std::sync::{Arc, Mutex};

use pour_proto::keys;
use pour_zenoh::zenoh::Session;
use tokio::task::JoinHandle;

use crate::cell::{Calibrations, SharedCalibrations};
use crate::error::{ServiceError, zerr};
use crate::pourlog::PourLog;

/// The book as the log kept it.
pub(crate) fn load(log: &PourLog) -> Result<SharedCalibrations, ServiceError> {
    Ok(Arc::new(Mutex::new(Calibrations::from_learnt(
        log.calibrations()?,
    ))))
}

/// Declares the site's calibrations queryable.
pub(crate) async fn serve(
    session: &Session,
    site: &str,
    log: Arc<Mutex<PourLog>>,
    book: SharedCalibrations,
) -> Result<JoinHandle<()>, ServiceError> {
    let queryable = session
        .declare_queryable(keys::service_calibrations(site)?)
        .await
        .map_err(zerr)?;
    Ok(tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let answer = CalibrationQuery::parse(query.parameters().as_str())
                .and_then(|q| answer(&log, &book, &q));
            let body = match answer {
                Ok(v) => v,
                Err(e) => serde_json::json!({ "error": e }),
            };
            let bytes = serde_json::to_vec(&body).unwrap_or_default();
            let _ = query.reply(query.key_expr().clone(), bytes).await;
        }
    }))
}

/// Parameters of a calibrations query (`container=c3;reset=true`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CalibrationQuery {
    pub container: Option<String>,
    pub reset: bool,
}

impl CalibrationQuery {
    /// Parses Zenoh selector parameters; unknown names are an error, and a
    /// reset names its container.
    pub fn parse(params: &str) -> Result<Self, String> {
        let mut q = Self::default();
        for pair in params.split([';', '&']).filter(|p| !p.is_empty()) {
            match pair.split_once('=').unwrap_or((pair, "")) {
                ("container", v) if !v.is_empty() => q.container = Some(v.to_owned()),
                ("reset", "true") => q.reset = true,
                ("reset", "false") => q.reset = false,
                (k, v) => return Err(format!("bad parameter {k}={v:?}")),
            }
        }
        if q.reset && q.container.is_none() {
            return Err("a reset names its container (container=ID)".into());
        }
        Ok(q)
    }
}

/// The calibrations asked for (JSON rows), or, for a reset, whether the
/// container had one; the log and the engines' book forget it together.
fn answer(
    log: &Mutex<PourLog>,
    book: &Mutex<Calibrations>,
    q: &CalibrationQuery,
) -> Result<serde_json::Value, String> {
    // One lock at a time: the pour records' task takes the log, then the book.
    if let (Some(id), true) = (&q.container, q.reset) {
        let kept = log
            .lock()
            .map_err(|_| "pour log unavailable")?
            .reset_calibration(id)
            .map_err(|e| e.to_string())?;
        let held = book
            .lock()
            .map_err(|_| "calibrations unavailable")?
            .reset(id);
        tracing::info!(container = %id, "end correction reset");
        return Ok(serde_json::json!({ "container_id": id, "reset": kept || held }));
    }
    let book = book.lock().map_err(|_| "calibrations unavailable")?;
    match &q.container {
        Some(id) => Ok(
            serde_json::to_value(book.get(id).into_iter().collect::<Vec<_>>())
                .map_err(|e| e.to_string())?,
        ),
        None => Ok(serde_json::to_value(book.all()).map_err(|e| e.to_string())?),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::EndCorrection;
    use crate::engine::PourSummary;
    use pour_proto::v1::{PourState, PourStatus};

    #[test]
    fn queries_parse_and_a_reset_must_name_its_container() {
        let q = CalibrationQuery::parse("container=c3;reset=true").unwrap();
        assert_eq!((q.container.as_deref(), q.reset), (Some("c3"), true));
        assert_eq!(
            CalibrationQuery::parse("").unwrap(),
            CalibrationQuery::default()
        );
        assert!(CalibrationQuery::parse("reset=true").is_err());
        assert!(CalibrationQuery::parse("reset=yes;container=c1").is_err());
        assert!(CalibrationQuery::parse("colour=red").is_err());
    }

    #[test]
    fn a_reset_forgets_in_the_log_and_in_the_book() {
        let log = PourLog::in_memory().unwrap();
        let pour = PourSummary {
            status: PourStatus {
                state: PourState::Done as i32,
                pour_id: 1,
                container_id: "c2".into(),
                ..PourStatus::default()
            },
            profile: None,
            scale_volume_ml: None,
            estimated_volume_ml: None,
            scale_h_air_mm: None,
            end_correction_fit: Some((1.5, 1.0)),
            course: Vec::new(),
        };
        log.record("lab/c1", &pour, 5).unwrap();
        let book = load(&log).unwrap();
        let log = Mutex::new(log);
        let all = answer(&log, &book, &CalibrationQuery::default()).unwrap();
        let rows: Vec<serde_json::Value> = serde_json::from_value(all).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0]["container_id"], "c2");
        let reset = CalibrationQuery::parse("container=c2;reset=true").unwrap();
        assert_eq!(answer(&log, &book, &reset).unwrap()["reset"], true);
        assert_eq!(book.lock().unwrap().get("c2"), None::<&EndCorrection>);
        assert_eq!(log.lock().unwrap().calibration("c2").unwrap(), None);
        assert_eq!(answer(&log, &book, &reset).unwrap()["reset"], false);
    }
}
