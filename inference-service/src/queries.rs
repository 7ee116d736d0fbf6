//! The service's queryables and what they answer: targets, operator
//! commands, container choices and the pour history. Each answer is a
//! reply, never an error the asker cannot see.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_proto::keys::{self, CellId, Key, Queryable};
use pour_proto::v1::{CommandKind, PourAck, PourCommand, TargetReply};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{decode, encode};
use tokio::task::JoinHandle;

use crate::engine::Inbound;
use crate::error::{ServiceError, zerr};
use crate::pourlog::PourLog;
use crate::router::Router;

/// Declares the per-cell queryables (targets, operator commands, container
/// choices); each is served by a task of its own.
pub(crate) async fn serve_cells(
    session: &Session,
    site: Option<&str>,
    router: &Arc<Router>,
) -> Result<Vec<JoinHandle<()>>, ServiceError> {
    let mut tasks = Vec::new();
    for kind in [Queryable::Target, Queryable::Control, Queryable::Container] {
        let queryable = session
            .declare_queryable(keys::queryable_of_all_cells(site, kind)?)
            .await
            .map_err(zerr)?;
        let router = router.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                if let Ok(key) = keys::parse(query.key_expr().as_str())
                    && !router.answers(key.cell())
                {
                    // Another worker's cell: dropping the query lets the
                    // asker's get finish with that worker's reply alone.
                    continue;
                }
                let router = router.clone();
                tokio::spawn(async move {
                    let reply = match kind {
                        Queryable::Control => answer_control(&router, &query).await,
                        Queryable::Container => answer_container(&router, &query).await,
                        _ => answer_target(&router, &query).await,
                    };
                    let _ = query.reply(query.key_expr().clone(), encode(&reply)).await;
                });
            }
        }));
    }
    Ok(tasks)
}

/// Declares the site's pour-history queryable, for the gateway (which
/// reaches the log only through Zenoh).
pub(crate) async fn serve_pours(
    session: &Session,
    site: &str,
    log: Arc<Mutex<PourLog>>,
) -> Result<JoinHandle<()>, ServiceError> {
    let pours_q = session
        .declare_queryable(keys::service_pours(site)?)
        .await
        .map_err(zerr)?;
    Ok(tokio::spawn(async move {
        while let Ok(query) = pours_q.recv_async().await {
            let body = answer_pours(&log, query.parameters().as_str());
            let _ = query.reply(query.key_expr().clone(), body).await;
        }
    }))
}

/// Declares the site's acknowledgement queryable: an operator's `PourAck`
/// is stored with the pour, and the answer is the pour's row (JSON) or
/// `{"error": ..}`. Every service of the site answers, each for its log.
pub(crate) async fn serve_acks(
    session: &Session,
    site: &str,
    log: Arc<Mutex<PourLog>>,
) -> Result<JoinHandle<()>, ServiceError> {
    let acks = session
        .declare_queryable(keys::pour_acks_of_site(site)?)
        .await
        .map_err(zerr)?;
    Ok(tokio::spawn(async move {
        while let Ok(query) = acks.recv_async().await {
            let body = answer_ack(&log, &query);
            let _ = query.reply(query.key_expr().clone(), body).await;
        }
    }))
}

fn answer_ack(log: &Mutex<PourLog>, query: &pour_zenoh::zenoh::query::Query) -> Vec<u8> {
    let key = query.key_expr().as_str();
    let stored = keys::cell_of_pour_ack(key)
        .ok_or_else(|| format!("{key} is not an acknowledgement key"))
        .and_then(|cell| {
            let payload = query.payload().ok_or("the query carries no PourAck")?;
            let ack: PourAck = decode(key, payload).map_err(|e| e.to_string())?;
            log.lock()
                .map_err(|_| "pour log unavailable".to_owned())?
                .acknowledge(&cell.to_string(), &ack)
                .map_err(|e| e.to_string())
        });
    match stored {
        Ok(row) => serde_json::to_vec(&row).unwrap_or_default(),
        Err(e) => serde_json::to_vec(&serde_json::json!({ "error": e })).unwrap_or_default(),
    }
}

/// Parameters of a pour-history query (`cell=lab/c1;from_ns=..;to_ns=..;limit=..`),
/// or of one pour with its course (`cell=lab/c1;pour_id=3[;started_ns=..]`).
#[derive(Debug, Clone, PartialEq)]
pub struct PourQuery {
    pub cell: Option<String>,
    pub from_ns: i64,
    pub to_ns: i64,
    pub limit: usize,
    pub pour_id: Option<u64>,
    pub started_ns: Option<i64>,
}

impl PourQuery {
    /// Parses Zenoh selector parameters; unknown names are an error.
    pub fn parse(params: &str) -> Result<Self, String> {
        let mut q = PourQuery {
            cell: None,
            from_ns: 0,
            to_ns: i64::MAX,
            limit: 100,
            pour_id: None,
            started_ns: None,
        };
        for pair in params.split([';', '&']).filter(|p| !p.is_empty()) {
            let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
            let num = |v: &str| {
                v.parse::<i64>()
                    .map_err(|_| format!("{k}={v:?} is not an integer"))
            };
            match k {
                "cell" => q.cell = Some(v.to_owned()),
                "from_ns" => q.from_ns = num(v)?,
                "to_ns" => q.to_ns = num(v)?,
                "limit" => q.limit = num(v)?.clamp(1, 1000) as usize,
                "pour_id" => q.pour_id = Some(num(v)?.max(0) as u64),
                "started_ns" => q.started_ns = Some(num(v)?),
                other => return Err(format!("unknown parameter {other:?}")),
            }
        }
        if q.pour_id.is_some() && q.cell.is_none() {
            return Err("pour_id needs a cell".into());
        }
        Ok(q)
    }
}

/// The JSON answer of the pour-history queryable: rows, or `{"error": ..}`.
fn answer_pours(log: &Mutex<PourLog>, params: &str) -> Vec<u8> {
    let rows = PourQuery::parse(params).and_then(|q| {
        let log = log.lock().map_err(|_| "pour log unavailable".to_owned())?;
        match (q.pour_id, q.cell.as_deref()) {
            (Some(id), Some(cell)) => log
                .pour(cell, id, q.started_ns)
                .map(|row| row.into_iter().collect()),
            _ => log.query(q.cell.as_deref(), q.from_ns, q.to_ns, q.limit),
        }
        .map_err(|e| e.to_string())
    });
    match rows {
        Ok(rows) => serde_json::to_vec(&rows).unwrap_or_default(),
        Err(e) => serde_json::to_vec(&serde_json::json!({ "error": e })).unwrap_or_default(),
    }
}

fn query_cell(query: &pour_zenoh::zenoh::query::Query) -> Result<CellId, String> {
    match keys::parse(query.key_expr().as_str()) {
        Ok(Key::Queryable { cell, .. }) => Ok(cell),
        Ok(_) => Err("not a queryable key".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn refused(error: String) -> TargetReply {
    TargetReply {
        accepted: false,
        error,
        ..TargetReply::default()
    }
}

/// Decodes a query's `M` and hands it to the cell's worker with a reply
/// channel; waits up to a second for the worker's answer.
async fn ask_worker<M, R>(
    router: &Router,
    query: &pour_zenoh::zenoh::query::Query,
    inbound: impl FnOnce(M, tokio::sync::oneshot::Sender<R>) -> Inbound,
) -> Result<R, TargetReply>
where
    M: prost::Message + prost::Name + Default,
{
    let cell = query_cell(query).map_err(refused)?;
    let Some(payload) = query.payload() else {
        return Err(refused(format!("the query carries no {}", M::NAME)));
    };
    let msg: M = decode(query.key_expr().as_str(), payload).map_err(|e| refused(e.to_string()))?;
    let (tx, rx) = tokio::sync::oneshot::channel();
    router.send(cell, inbound(msg, tx));
    match tokio::time::timeout(Duration::from_secs(1), rx).await {
        Ok(Ok(answer)) => Ok(answer),
        _ => Err(refused("the service is overloaded; try again".into())),
    }
}

async fn answer_target(router: &Router, query: &pour_zenoh::zenoh::query::Query) -> TargetReply {
    ask_worker(router, query, Inbound::Target)
        .await
        .unwrap_or_else(|r| r)
}

/// An operator's choice of container (`ContainerSpec`).
async fn answer_container(router: &Router, query: &pour_zenoh::zenoh::query::Query) -> TargetReply {
    ask_worker(router, query, Inbound::Container)
        .await
        .unwrap_or_else(|r| r)
}

async fn answer_control(router: &Router, query: &pour_zenoh::zenoh::query::Query) -> TargetReply {
    let answer = ask_worker(router, query, |cmd: PourCommand, tx| {
        let kind = CommandKind::try_from(cmd.kind).unwrap_or(CommandKind::Unspecified);
        Inbound::Command(kind, tx)
    })
    .await;
    match answer {
        Ok(Ok(status)) => TargetReply {
            accepted: true,
            target_h_air_mm: status.target_h_air_mm,
            error: String::new(),
            state: status.state,
        },
        Ok(Err(e)) => refused(e),
        Err(r) => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pour_queries_parse_and_refuse_what_they_do_not_know() {
        let q = PourQuery::parse("cell=lab/c1;from_ns=5;limit=5000").unwrap();
        assert_eq!(q.cell.as_deref(), Some("lab/c1"));
        assert_eq!((q.from_ns, q.to_ns, q.limit), (5, i64::MAX, 1000));
        assert_eq!(PourQuery::parse("").unwrap().limit, 100);
        let one = PourQuery::parse("cell=lab/c1;pour_id=3;started_ns=7").unwrap();
        assert_eq!((one.pour_id, one.started_ns), (Some(3), Some(7)));
        assert!(PourQuery::parse("pour_id=3").unwrap_err().contains("cell"));
        assert!(PourQuery::parse("limit=x").unwrap_err().contains("limit"));
        assert!(
            PourQuery::parse("colour=red")
                .unwrap_err()
                .contains("colour")
        );
    }
}
