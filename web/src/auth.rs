//! Bearer tokens with roles. Tokens are stored only as argon2 hashes (PHC
//! strings, made by `pour-web hash-token`) and checked by argon2's
//! verification, which compares in constant time. Viewers read, operators
//! also act; reading can be left open. Mutating calls are rate limited per
//! token by a token bucket.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use argon2::Argon2;
use argon2::password_hash::rand_core::OsRng;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use serde::Deserialize;

use crate::session::Sessions;

#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Deserialize,
    serde::Serialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Viewer,
    Operator,
}

/// One configured token.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenEntry {
    /// Who holds it (for logs and rate limits).
    pub name: String,
    pub role: Role,
    /// argon2 PHC string of the token.
    pub hash: String,
}

/// The tokens file: `{"open_read": true, "tokens": [{"name", "role", "hash"}]}`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokensFile {
    #[serde(default = "yes")]
    pub open_read: bool,
    pub tokens: Vec<TokenEntry>,
}

fn yes() -> bool {
    true
}

#[derive(Debug, thiserror::Error)]
pub enum AuthConfigError {
    #[error("reading tokens file {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("token {name:?}: its hash is not an argon2 PHC string: {reason}")]
    BadHash { name: String, reason: String },
}

/// Who a request is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    pub name: String,
    pub role: Role,
}

/// Why a request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Denied {
    /// No or unknown token (401).
    Unauthenticated,
    /// Known token without the role (403).
    Forbidden,
}

/// Verified and refused tokens, by their SHA-256: argon2 is meant to be
/// slow (tens of ms per token configured), so each bearer is verified once.
#[derive(Debug, Default)]
struct Verdicts {
    verified: HashMap<[u8; 32], Caller>,
    refused: std::collections::HashSet<[u8; 32]>,
}

/// Verdicts kept of each kind before they are forgotten (and verified again).
const VERDICTS_KEPT: usize = 4096;

/// SHA-256 of a secret: what the gateway keeps instead of it.
pub(crate) fn digest(bearer: &str) -> [u8; 32] {
    let d = ring::digest::digest(&ring::digest::SHA256, bearer.as_bytes());
    let mut out = [0u8; 32];
    out.copy_from_slice(d.as_ref());
    out
}

#[derive(Debug)]
pub struct Auth {
    open_read: bool,
    tokens: Vec<TokenEntry>,
    verdicts: Mutex<Verdicts>,
    /// Signed-in browsers (`crate::session`).
    pub sessions: Sessions,
}

impl Auth {
    /// No tokens at all: everything open (the loopback demo).
    pub fn open() -> Self {
        Self {
            open_read: true,
            tokens: Vec::new(),
            verdicts: Mutex::default(),
            sessions: Sessions::default(),
        }
    }

    pub fn from_file(path: &Path) -> Result<Self, AuthConfigError> {
        let err = |reason: String| AuthConfigError::Read {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let file: TokensFile = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        Self::new(file)
    }

    pub fn new(file: TokensFile) -> Result<Self, AuthConfigError> {
        for t in &file.tokens {
            PasswordHash::new(&t.hash).map_err(|e| AuthConfigError::BadHash {
                name: t.name.clone(),
                reason: e.to_string(),
            })?;
        }
        Ok(Self {
            open_read: file.open_read,
            tokens: file.tokens,
            verdicts: Mutex::default(),
            sessions: Sessions::default(),
        })
    }

    /// Whether mutating calls are open (no tokens configured).
    pub fn is_open(&self) -> bool {
        self.tokens.is_empty()
    }

    /// The bearer of an `Authorization` header value, if it has one.
    pub fn bearer(header: Option<&str>) -> Option<&str> {
        header
            .and_then(|h| h.strip_prefix("Bearer "))
            .map(str::trim)
            .filter(|t| !t.is_empty())
    }

    /// What is known of `bearer` without argon2: `Some(Some(caller))`
    /// verified, `Some(None)` refused, `None` not seen yet.
    pub fn known(&self, bearer: &str) -> Option<Option<Caller>> {
        let key = digest(bearer);
        let v = self
            .verdicts
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(c) = v.verified.get(&key) {
            return Some(Some(c.clone()));
        }
        v.refused.contains(&key).then_some(None)
    }

    /// Verifies `bearer` with argon2 and keeps the verdict (slow: call it
    /// off the async workers, e.g. from `spawn_blocking`).
    pub fn verify(&self, bearer: &str) -> Option<Caller> {
        if let Some(known) = self.known(bearer) {
            return known;
        }
        let caller = self.identify(bearer);
        let key = digest(bearer);
        let mut v = self
            .verdicts
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        match &caller {
            Some(c) => {
                if v.verified.len() >= VERDICTS_KEPT {
                    v.verified.clear();
                }
                v.verified.insert(key, c.clone());
            }
            None => {
                if v.refused.len() >= VERDICTS_KEPT {
                    v.refused.clear();
                }
                v.refused.insert(key);
            }
        }
        caller
    }

    fn identify(&self, bearer: &str) -> Option<Caller> {
        let argon = Argon2::default();
        self.tokens.iter().find_map(|t| {
            let hash = PasswordHash::new(&t.hash).ok()?;
            argon
                .verify_password(bearer.as_bytes(), &hash)
                .ok()
                .map(|()| Caller {
                    name: t.name.clone(),
                    role: t.role,
                })
        })
    }

    /// Checks a request's credential for a call that needs `role` at
    /// `now_ns`: its bearer token, or else its session cookie.
    pub fn check_headers(
        &self,
        headers: &axum::http::HeaderMap,
        role: Role,
        now_ns: i64,
    ) -> Result<Caller, Denied> {
        let header = headers
            .get(axum::http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok());
        if header.is_none()
            && !self.is_open()
            && let Some(id) = crate::session::cookie_of(headers)
        {
            let caller = self
                .sessions
                .caller(id, now_ns)
                .ok_or(Denied::Unauthenticated)?;
            return if caller.role >= role {
                Ok(caller)
            } else {
                Err(Denied::Forbidden)
            };
        }
        self.check(header, role)
    }

    /// Checks an `Authorization` header value for a call that needs `role`.
    pub fn check(&self, header: Option<&str>, role: Role) -> Result<Caller, Denied> {
        let anonymous = Caller {
            name: "anonymous".into(),
            role: Role::Operator,
        };
        if self.is_open() || (role == Role::Viewer && self.open_read && header.is_none()) {
            return Ok(anonymous);
        }
        let bearer = Self::bearer(header).ok_or(Denied::Unauthenticated)?;
        let caller = self.verify(bearer).ok_or(Denied::Unauthenticated)?;
        if caller.role >= role {
            Ok(caller)
        } else {
            Err(Denied::Forbidden)
        }
    }
}

/// The PHC string to put in the tokens file for `token`.
pub fn hash_token(token: &str) -> Result<String, String> {
    let salt = SaltString::generate(&mut OsRng);
    Argon2::default()
        .hash_password(token.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| e.to_string())
}

/// Callers (or addresses) whose buckets are kept before the full ones are
/// forgotten.
const BUCKETS_KEPT: usize = 4096;

/// Token buckets per caller: `burst` calls at once, refilled at `per_s`.
#[derive(Debug)]
pub struct RateLimiter {
    burst: f64,
    per_s: f64,
    buckets: Mutex<HashMap<String, (f64, i64)>>,
}

impl RateLimiter {
    pub fn new(burst: u32, per_s: f64) -> Self {
        Self {
            burst: f64::from(burst),
            per_s,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Takes one call for `who` at `now_ns`; false when over the limit.
    pub fn allow(&self, who: &str, now_ns: i64) -> bool {
        let mut b = self
            .buckets
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if b.len() >= BUCKETS_KEPT && !b.contains_key(who) {
            // Full buckets are all there is to forget: refilled ones are idle.
            let (burst, per_s) = (self.burst, self.per_s);
            b.retain(|_, (tokens, last)| {
                (*tokens + (now_ns - *last).max(0) as f64 / 1e9 * per_s) < burst
            });
        }
        let (tokens, last) = b.entry(who.to_owned()).or_insert((self.burst, now_ns));
        let refill = (now_ns - *last).max(0) as f64 / 1e9 * self.per_s;
        *tokens = (*tokens + refill).min(self.burst);
        *last = now_ns;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn auth(open_read: bool) -> Auth {
        Auth::new(TokensFile {
            open_read,
            tokens: vec![
                TokenEntry {
                    name: "eve".into(),
                    role: Role::Viewer,
                    hash: hash_token("view-secret").unwrap(),
                },
                TokenEntry {
                    name: "oscar".into(),
                    role: Role::Operator,
                    hash: hash_token("op-secret").unwrap(),
                },
            ],
        })
        .unwrap()
    }

    #[test]
    fn roles_and_tokens() {
        let a = auth(true);
        assert!(a.check(None, Role::Viewer).is_ok(), "open reading");
        assert_eq!(a.check(None, Role::Operator), Err(Denied::Unauthenticated));
        assert_eq!(
            a.check(Some("Bearer wrong"), Role::Operator),
            Err(Denied::Unauthenticated)
        );
        assert_eq!(
            a.check(Some("Bearer view-secret"), Role::Operator),
            Err(Denied::Forbidden)
        );
        let op = a.check(Some("Bearer op-secret"), Role::Operator).unwrap();
        assert_eq!(op.name, "oscar");
        assert_eq!(
            a.check(Some("op-secret"), Role::Operator),
            Err(Denied::Unauthenticated)
        );
        let closed = auth(false);
        assert_eq!(
            closed.check(None, Role::Viewer),
            Err(Denied::Unauthenticated)
        );
        assert!(
            closed
                .check(Some("Bearer view-secret"), Role::Viewer)
                .is_ok()
        );
    }

    #[test]
    fn a_bad_hash_in_the_file_is_named() {
        let e = Auth::new(TokensFile {
            open_read: true,
            tokens: vec![TokenEntry {
                name: "bob".into(),
                role: Role::Viewer,
                hash: "plaintext".into(),
            }],
        })
        .unwrap_err();
        assert!(e.to_string().contains("bob"), "{e}");
    }

    #[test]
    fn the_bucket_refills() {
        let r = RateLimiter::new(2, 1.0);
        assert!(r.allow("a", 0));
        assert!(r.allow("a", 0));
        assert!(!r.allow("a", 0));
        assert!(r.allow("b", 0), "per caller");
        assert!(r.allow("a", 1_000_000_000));
    }
}
