//! Sign-in sessions. A browser's `EventSource` cannot send an
//! `Authorization` header, so a gateway whose reads are closed would leave
//! the dashboard's live streams unauthenticated. The dashboard therefore
//! trades its bearer token for a session cookie at `POST /api/session`:
//! `HttpOnly` (page scripts cannot read it), `SameSite=Strict` (no other
//! site's page makes the browser send it). The cookie holds 32 random
//! bytes; the gateway keeps only their SHA-256, with the caller and an
//! expiry, for at most `KEPT` sessions.

use std::collections::HashMap;
use std::sync::Mutex;

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use ring::rand::{SecureRandom, SystemRandom};
use serde::Serialize;
use utoipa::ToSchema;

use crate::api::Shared;
use crate::auth::{Auth, Caller, Role, digest};
use crate::error::{ApiError, ErrorBody};
use pour_zenoh::now_ns;

/// The cookie's name.
pub const COOKIE: &str = "pour_session";
/// How long a session lasts, s.
pub const LIFETIME_S: i64 = 12 * 3600;
/// Sessions kept; beyond it the one nearest its end is forgotten.
const KEPT: usize = 4096;

/// Open sessions, by the digest of their id.
#[derive(Debug, Default)]
pub struct Sessions {
    open: Mutex<HashMap<[u8; 32], (Caller, i64)>>,
}

impl Sessions {
    /// A new session for `caller` from `now_ns`: its id (64 hex digits), or
    /// `None` when the OS gives no random bytes.
    pub fn open(&self, caller: Caller, now_ns: i64) -> Option<String> {
        let mut bytes = [0u8; 32];
        SystemRandom::new().fill(&mut bytes).ok()?;
        let id: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let mut open = self.lock();
        open.retain(|_, (_, end)| *end > now_ns);
        if open.len() >= KEPT
            && let Some(k) = open
                .iter()
                .min_by_key(|(_, (_, end))| *end)
                .map(|(k, _)| *k)
        {
            open.remove(&k);
        }
        open.insert(digest(&id), (caller, now_ns + LIFETIME_S * 1_000_000_000));
        Some(id)
    }

    /// Who session `id` is, if it is open at `now_ns`.
    pub fn caller(&self, id: &str, now_ns: i64) -> Option<Caller> {
        let open = self.lock();
        open.get(&digest(id))
            .filter(|(_, end)| *end > now_ns)
            .map(|(c, _)| c.clone())
    }

    pub fn close(&self, id: &str) {
        self.lock().remove(&digest(id));
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<[u8; 32], (Caller, i64)>> {
        self.open
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// The session id a request's `Cookie` headers carry, if any.
pub fn cookie_of(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == COOKIE)
        .map(|(_, value)| value)
}

/// Who signed in.
#[derive(Debug, Serialize, ToSchema)]
pub struct SignedIn {
    pub name: String,
    pub role: Role,
    /// Seconds the session lasts (0: the gateway is open, no session needed).
    pub expires_in_s: i64,
}

#[utoipa::path(post, path = "/api/session",
    description = "Trades the bearer token for a session cookie (HttpOnly, SameSite=Strict) that authenticates the live streams",
    responses((status = 200, body = SignedIn), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 429, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn sign_in(State(s): State<Shared>, headers: HeaderMap) -> Result<Response, ApiError> {
    if s.auth.is_open() {
        let who = SignedIn {
            name: "anonymous".into(),
            role: Role::Operator,
            expires_in_s: 0,
        };
        return Ok(Json(who).into_response());
    }
    let bearer = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    if Auth::bearer(bearer).is_none() {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "sign in with a bearer token (Authorization: Bearer TOKEN)",
        ));
    }
    let caller = s
        .auth
        .check(bearer, Role::Viewer)
        .map_err(|_| ApiError::new(StatusCode::UNAUTHORIZED, "unknown token"))?;
    let id = s
        .auth
        .sessions
        .open(caller.clone(), now_ns())
        .ok_or_else(|| ApiError::unavailable("no random bytes for a session id"))?;
    let cookie = format!("{COOKIE}={id}; HttpOnly; SameSite=Strict; Path=/; Max-Age={LIFETIME_S}");
    let who = SignedIn {
        name: caller.name,
        role: caller.role,
        expires_in_s: LIFETIME_S,
    };
    let mut response = Json(who).into_response();
    if let Ok(v) = HeaderValue::from_str(&cookie) {
        response.headers_mut().insert(header::SET_COOKIE, v);
    }
    Ok(response)
}

#[utoipa::path(delete, path = "/api/session", description = "Ends the session of the request's cookie",
    responses((status = 204, description = "signed out")))]
pub async fn sign_out(State(s): State<Shared>, headers: HeaderMap) -> Response {
    if let Some(id) = cookie_of(&headers) {
        s.auth.sessions.close(id);
    }
    let clear = format!("{COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    let mut response = StatusCode::NO_CONTENT.into_response();
    if let Ok(v) = HeaderValue::from_str(&clear) {
        response.headers_mut().insert(header::SET_COOKIE, v);
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    fn caller() -> Caller {
        Caller {
            name: "eve".into(),
            role: Role::Viewer,
        }
    }

    #[test]
    fn a_session_ends_and_can_be_closed() {
        let s = Sessions::default();
        let id = s.open(caller(), 0).unwrap();
        assert_eq!(id.len(), 64);
        assert_eq!(s.caller(&id, 1).unwrap().name, "eve");
        assert!(
            s.caller(&id, LIFETIME_S * 1_000_000_000).is_none(),
            "expired"
        );
        let id = s.open(caller(), 0).unwrap();
        s.close(&id);
        assert!(s.caller(&id, 1).is_none(), "closed");
        assert!(s.caller("guess", 1).is_none());
    }

    #[test]
    fn the_store_is_bounded() {
        let s = Sessions::default();
        let first = s.open(caller(), 0).unwrap();
        for i in 1..=KEPT as i64 {
            s.open(caller(), i).unwrap();
        }
        assert_eq!(s.lock().len(), KEPT);
        assert!(
            s.caller(&first, KEPT as i64 + 1).is_none(),
            "the oldest went"
        );
    }

    #[test]
    fn the_cookie_is_found_among_others() {
        let mut h = HeaderMap::new();
        h.insert(
            header::COOKIE,
            HeaderValue::from_static("a=1; pour_session=abc; b=2"),
        );
        assert_eq!(cookie_of(&h), Some("abc"));
        assert_eq!(cookie_of(&HeaderMap::new()), None);
    }
}
