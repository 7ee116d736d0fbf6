//! Live streams over server-sent events. Each stream is computed from the
//! latest state when the client is ready for it, at most 10 times a second,
//! so a slow client gets the newest values and never an unbounded queue.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::stream::{self, Stream};

use crate::api::Shared;
use crate::auth::Role;
use crate::error::ApiError;
use crate::signals::base64;
use pour_zenoh::now_ns;

const PERIOD: Duration = Duration::from_millis(100);

fn authorize(s: &Shared, headers: &HeaderMap) -> Result<(), ApiError> {
    s.auth
        .check_headers(headers, Role::Viewer, now_ns())
        .map(|_| ())
        .map_err(|_| {
            ApiError::new(
                axum::http::StatusCode::UNAUTHORIZED,
                "a valid bearer token is required",
            )
        })
}

/// Emits `snapshot()` as event `name` whenever it changed, polled every 100 ms.
fn changes(
    name: &'static str,
    snapshot: impl Fn() -> Option<String> + Send + 'static,
) -> impl Stream<Item = Result<Event, Infallible>> {
    let mut tick = tokio::time::interval(PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    stream::unfold(
        (tick, String::new(), snapshot),
        move |(mut tick, last, snap)| async move {
            loop {
                tick.tick().await;
                match snap() {
                    Some(now) if now != last => {
                        let ev = Event::default().event(name).data(now.clone());
                        return Some((Ok(ev), (tick, now, snap)));
                    }
                    Some(_) => continue,
                    None => return None,
                }
            }
        },
    )
}

#[utoipa::path(get, path = "/api/events",
    responses((status = 200, description = "event `cells`: the overview (a CellSummary array) whenever it changes")))]
pub async fn overview(
    State(s): State<Shared>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    authorize(&s, &headers)?;
    let view = s.link.view.clone();
    let stream = changes("cells", move || {
        let list = view.lock().list(now_ns());
        // Ages change every tick; leave them out of the comparison's input.
        serde_json::to_string(&list).ok()
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}

#[utoipa::path(get, path = "/api/cells/{cell}/events", params(("cell" = String, Path, description = "a cell id of the site", example = "c1")),
    responses((status = 200, description = "event `cell`: {detail: CellDetail, columns, ft, signals_seq} whenever something changed: the detail, new spectrogram columns (each 128 bins, 0-4 kHz, dB -60..40 as bytes 0-255, in base64) and new F/T points [t, Fx, Fy, Fz, |F|] (at most 25 a second); `signals_seq` [columns, points] counts what the cell's signals have had so far, so an event continues exactly where the last ended. An event with `signals_from` replaces the spectrogram and F/T drawn so far: `pour_start` (the current or last pour from its start, at most 90 s), `pour_joined` (from when the gateway heard of it) or `open` (from now: the cell is not recorded); the first event always has it, and also carries `course`, the current (or last) pour so far as points [t_s, estimate, raw, truth, target, sigma] (10 a second, at most 90 s), and `course_pour_id`"),
        (status = 404, body = crate::error::ErrorBody)))]
pub async fn cell_events(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(cell): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    authorize(&s, &headers)?;
    let id = pour_proto::keys::CellId::new(&s.link.site, &cell)
        .map_err(|e| ApiError::bad_request(format!("cell {cell:?}: {e}")))?;
    if !s.link.view.lock().contains(&id) {
        return Err(ApiError::not_found(format!("no cell {cell:?}")));
    }
    // The cell's signals, shared with its other watchers: recorded since its
    // pour began, or heard from now on.
    let watcher = s.link.signals.watch(&id);
    let view = s.link.view.clone();
    let mut tick = tokio::time::interval(PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // The first event carries the pour so far; the later ones what is new,
    // sent whenever there is some or the detail changed.
    let stream = stream::unfold(
        (tick, watcher, true, String::new()),
        move |(mut tick, mut watcher, first, last)| {
            let (view, id) = (view.clone(), id.clone());
            async move {
                loop {
                    tick.tick().await;
                    let (detail, course) = {
                        let v = view.lock();
                        (
                            v.detail(&id, now_ns())?,
                            first.then(|| v.course(&id)).flatten(),
                        )
                    };
                    let detail = serde_json::to_value(&detail).ok()?;
                    let shown = detail.to_string();
                    let delta = watcher.delta();
                    if !first && delta.is_empty() && shown == last {
                        continue;
                    }
                    let columns: Vec<String> = delta.columns.iter().map(|c| base64(c)).collect();
                    let mut body = serde_json::json!({
                        "detail": detail,
                        "columns": columns,
                        "ft": delta.ft,
                        "signals_seq": delta.next,
                    });
                    if let Some(from) = delta.reset {
                        body["signals_from"] = from.as_str().into();
                    }
                    if let Some((pour_id, points)) = course {
                        body["course"] = serde_json::json!(points);
                        body["course_pour_id"] = serde_json::json!(pour_id);
                    }
                    let ev = Event::default().event("cell").data(body.to_string());
                    return Some((Ok(ev), (tick, watcher, false, shown)));
                }
            }
        },
    );
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}
