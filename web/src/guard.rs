//! The gateway's defences, as middleware in front of the handlers:
//!
//! - `verify_tokens`: a bearer not seen before is verified with argon2 on a
//!   blocking thread, never on the async workers, and the verdict is kept
//!   (`Auth::verify`), two at a time at most (argon2 is slow and takes
//!   memory by design); each unknown bearer costs its address an attempt
//!   before any work, so an address that keeps presenting bad tokens is
//!   refused (429) at once, even in a burst, while tokens already verified
//!   pass whatever their address did (an operator's stop next to a flood).
//! - `same_origin`: a mutating call from a browser page of another origin
//!   is refused (403), so an open gateway cannot be driven by any web page
//!   its operator happens to visit.
//! - `stream_slots`: at most `max_streams` live event streams (503 beyond).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use axum::body::Body;
use axum::extract::{ConnectInfo, Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;

use crate::api::Shared;
use crate::auth::{Auth, RateLimiter};
use crate::error::ApiError;
use pour_zenoh::now_ns;

/// Bad tokens an address may present at once, and per second after that.
const FAILURES_BURST: u32 = 10;
const FAILURES_PER_S: f64 = 2.0;

/// What the middleware shares.
#[derive(Debug)]
pub struct Guards {
    pub state: Shared,
    failures: RateLimiter,
    live_streams: AtomicUsize,
    max_streams: usize,
    origins: Vec<String>,
    verifying: tokio::sync::Semaphore,
    /// New tokens waiting for `verifying`.
    queued_checks: AtomicUsize,
    /// Answers by class, for `/metrics`.
    pub counters: crate::metrics::Counters,
    /// Requests refused for their credentials (401, or 429 for bad tokens).
    refused_credentials: AtomicU64,
}

/// argon2 verifications run at once, whatever the number of addresses.
const VERIFYING_AT_ONCE: usize = 2;
/// New tokens waiting for a verification at most; more are refused (429).
const MAX_QUEUED_CHECKS: usize = 16;
/// How long a new token waits for a verification before it is refused.
const QUEUED_CHECK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

impl Guards {
    pub fn new(state: Shared, max_streams: usize, origins: Vec<String>) -> Arc<Self> {
        Arc::new(Self {
            state,
            failures: RateLimiter::new(FAILURES_BURST, FAILURES_PER_S),
            live_streams: AtomicUsize::new(0),
            max_streams,
            origins,
            verifying: tokio::sync::Semaphore::new(VERIFYING_AT_ONCE),
            queued_checks: AtomicUsize::new(0),
            counters: crate::metrics::Counters::default(),
            refused_credentials: AtomicU64::new(0),
        })
    }

    /// Live event streams open now.
    pub fn live_streams(&self) -> usize {
        self.live_streams.load(Ordering::Acquire)
    }

    /// Requests refused for their credentials so far.
    pub fn refused_credentials(&self) -> u64 {
        self.refused_credentials.load(Ordering::Relaxed)
    }
}

fn bearer_of(req: &Request) -> Option<String> {
    let h = req.headers().get(header::AUTHORIZATION)?.to_str().ok();
    Auth::bearer(h).map(str::to_owned)
}

pub async fn verify_tokens(State(g): State<Arc<Guards>>, req: Request, next: Next) -> Response {
    let auth = &g.state.auth;
    let addr = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip().to_string());
    let bearer = bearer_of(&req);
    // A bearer with a verdict already passes on to the handler's check.
    let unknown = bearer.filter(|t| !auth.is_open() && auth.known(t).is_none());
    if let Some(token) = &unknown {
        // Each unknown bearer costs its address an attempt before any work,
        // so that a burst of them at once cannot outrun the limit.
        if let Some(a) = &addr
            && !g.failures.allow(a, now_ns())
        {
            g.refused_credentials.fetch_add(1, Ordering::Relaxed);
            return ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "too many bad tokens from this address; slow down",
            )
            .into_response();
        }
        // argon2 takes ~19 MiB and tens of ms a try: a few at a time, and
        // a bounded queue, so that a flood is refused at once rather than
        // left waiting into timeouts (a slow, loaded machine included).
        let queued = g.queued_checks.fetch_add(1, Ordering::AcqRel);
        let permit = if queued < MAX_QUEUED_CHECKS {
            tokio::time::timeout(QUEUED_CHECK_WAIT, g.verifying.acquire())
                .await
                .ok()
                .and_then(Result::ok)
        } else {
            None
        };
        g.queued_checks.fetch_sub(1, Ordering::AcqRel);
        let Some(_permit) = permit else {
            g.refused_credentials.fetch_add(1, Ordering::Relaxed);
            return ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "too many new tokens to check at once; try again",
            )
            .into_response();
        };
        let (state, token) = (g.state.clone(), token.clone());
        let _ = tokio::task::spawn_blocking(move || state.auth.verify(&token)).await;
    }
    let response = next.run(req).await;
    if response.status() == StatusCode::UNAUTHORIZED {
        g.refused_credentials.fetch_add(1, Ordering::Relaxed);
    }
    if response.status() == StatusCode::UNAUTHORIZED
        && unknown.is_none()
        && let Some(a) = &addr
    {
        g.failures.allow(a, now_ns());
    }
    response
}

pub async fn same_origin(State(g): State<Arc<Guards>>, req: Request, next: Next) -> Response {
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    let origin = req
        .headers()
        .get(header::ORIGIN)
        .and_then(|v| v.to_str().ok());
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok());
    if mutating && let Some(origin) = origin {
        let own = host.is_some_and(|h| {
            origin
                .split_once("://")
                .is_some_and(|(_, rest)| rest.trim_end_matches('/') == h)
        });
        if !own && !g.origins.iter().any(|o| o == origin) {
            return ApiError::new(
                StatusCode::FORBIDDEN,
                format!("a change from origin {origin:?} is refused (not this gateway's page)"),
            )
            .into_response();
        }
    }
    next.run(req).await
}

/// Releases a stream's slot when its body is dropped.
struct Slot(Arc<Guards>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.live_streams.fetch_sub(1, Ordering::AcqRel);
    }
}

pub async fn stream_slots(State(g): State<Arc<Guards>>, req: Request, next: Next) -> Response {
    let taken = g.live_streams.fetch_add(1, Ordering::AcqRel);
    let slot = Slot(g.clone());
    if taken >= g.max_streams {
        drop(slot);
        return ApiError::unavailable(format!(
            "{} live event streams already; try again later",
            g.max_streams
        ))
        .into_response();
    }
    let response = next.run(req).await;
    let (parts, body) = response.into_parts();
    let body = Body::from_stream(body.into_data_stream().map(move |chunk| {
        let _held = &slot;
        chunk
    }));
    Response::from_parts(parts, body)
}
