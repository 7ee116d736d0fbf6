//! The gateway's defences (issue 26, point 11), through the whole router:
//! event streams beyond the cap get 503 and a closed one frees its slot; a
//! change from another origin's page is refused; an address that floods bad
//! tokens is refused before any argon2 work, while an operator whose token
//! was verified still stops a pour from the same address.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::{Request, StatusCode, header};
use pour_web::api::{AppState, HttpConfig, router};
use pour_web::auth::{Auth, RateLimiter, Role, TokenEntry, TokensFile, hash_token};
use pour_web::link::Link;
use tower::ServiceExt;

async fn app(open_read: bool, max_streams: usize) -> (Router, pour_zenoh::zenoh::Session) {
    let (session, other) = pour_zenoh::loopback_pair().await.unwrap();
    let auth = Auth::new(TokensFile {
        open_read,
        tokens: vec![TokenEntry {
            name: "operator".into(),
            role: Role::Operator,
            hash: hash_token("o-token").unwrap(),
        }],
    })
    .unwrap();
    let state = Arc::new(AppState {
        link: Link::start(session, "lab").await.unwrap(),
        auth,
        limiter: RateLimiter::new(10, 5.0),
    });
    let http = HttpConfig {
        max_streams,
        ..HttpConfig::default()
    };
    (router(state, &http), other)
}

fn request(method: &str, uri: &str, headers: &[(header::HeaderName, &str)]) -> Request<Body> {
    let mut req = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        req = req.header(k, *v);
    }
    let mut req = req.body(Body::empty()).unwrap();
    let from: SocketAddr = "192.0.2.7:40000".parse().unwrap();
    req.extensions_mut().insert(ConnectInfo(from));
    req
}

#[tokio::test(flavor = "multi_thread")]
async fn event_streams_beyond_the_cap_get_503_until_one_closes() {
    let (app, _z) = app(true, 2).await;
    let open = || app.clone().oneshot(request("GET", "/api/events", &[]));
    let first = open().await.unwrap();
    let second = open().await.unwrap();
    assert_eq!(
        (first.status(), second.status()),
        (StatusCode::OK, StatusCode::OK)
    );
    let third = open().await.unwrap();
    assert_eq!(third.status(), StatusCode::SERVICE_UNAVAILABLE);
    drop(first);
    let fourth = open().await.unwrap();
    assert_eq!(
        fourth.status(),
        StatusCode::OK,
        "a closed stream frees its slot"
    );
    drop(second);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_change_from_another_origins_page_is_refused() {
    let (app, _z) = app(true, 8).await;
    let body = |origin: &'static str| {
        request(
            "POST",
            "/api/cells/c1/stop",
            &[(header::HOST, "127.0.0.1:8080"), (header::ORIGIN, origin)],
        )
    };
    let foreign = app
        .clone()
        .oneshot(body("http://evil.example"))
        .await
        .unwrap();
    assert_eq!(foreign.status(), StatusCode::FORBIDDEN);
    // Its own page passes the check (and is then asked for a token).
    let own = app
        .clone()
        .oneshot(body("http://127.0.0.1:8080"))
        .await
        .unwrap();
    assert_eq!(own.status(), StatusCode::UNAUTHORIZED);
    // Reading from anywhere is not a change.
    let get = request(
        "GET",
        "/api/cells",
        &[
            (header::HOST, "127.0.0.1:8080"),
            (header::ORIGIN, "http://evil.example"),
        ],
    );
    assert_eq!(
        app.clone().oneshot(get).await.unwrap().status(),
        StatusCode::OK
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_bad_tokens_is_refused_and_a_verified_operator_still_stops() {
    let (app, _z) = app(false, 8).await;
    let call = |token: String, uri: &'static str, method: &'static str| {
        let app = app.clone();
        async move {
            let auth = format!("Bearer {token}");
            let req = request(method, uri, &[(header::AUTHORIZATION, auth.as_str())]);
            app.oneshot(req).await.unwrap().status()
        }
    };
    // The operator signed in once (its token verified; the cell is unknown here).
    assert_eq!(
        call("o-token".into(), "/api/cells/c1/stop", "POST").await,
        StatusCode::NOT_FOUND
    );
    let mut statuses = Vec::new();
    let flood = Instant::now();
    for i in 0..40 {
        statuses.push(call(format!("guess-{i}"), "/api/cells", "GET").await);
    }
    let took = flood.elapsed();
    let refused = statuses
        .iter()
        .filter(|s| **s == StatusCode::TOO_MANY_REQUESTS)
        .count();
    println!("40 bad tokens from one address in {took:?}: {refused} refused before argon2");
    // The operator's sign-in took one of the address's ten attempts.
    assert!(
        statuses[..9].iter().all(|s| *s == StatusCode::UNAUTHORIZED),
        "{statuses:?}"
    );
    assert!(refused >= 25, "{statuses:?}");
    // The operator's stop from the same address: neither 429 nor slow.
    let asked = Instant::now();
    let st = call("o-token".into(), "/api/cells/c1/stop", "POST").await;
    assert_eq!(st, StatusCode::NOT_FOUND, "reached the handler");
    assert!(
        asked.elapsed() < Duration::from_millis(200),
        "{:?}",
        asked.elapsed()
    );
}

/// The dashboard's event streams with closed reads: a browser cannot send a
/// bearer header on an `EventSource`, so it signs in for a cookie.
#[tokio::test(flavor = "multi_thread")]
async fn closed_reads_stream_to_a_signed_in_browser_only() {
    let (app, _z) = app(false, 8).await;
    let call = |req| app.clone().oneshot(req);
    let stream = call(request("GET", "/api/events", &[])).await.unwrap();
    assert_eq!(stream.status(), StatusCode::UNAUTHORIZED, "no credential");
    let refused = call(request("POST", "/api/session", &[])).await.unwrap();
    assert_eq!(
        refused.status(),
        StatusCode::UNAUTHORIZED,
        "sign-in needs a token"
    );
    let auth = [(header::AUTHORIZATION, "Bearer o-token")];
    let signed = call(request("POST", "/api/session", &auth)).await.unwrap();
    assert_eq!(signed.status(), StatusCode::OK);
    let set = signed.headers()[header::SET_COOKIE]
        .to_str()
        .unwrap()
        .to_owned();
    for attribute in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(set.contains(attribute), "{set}");
    }
    let cookie = set.split(';').next().unwrap().to_owned();
    let with_cookie = [(header::COOKIE, cookie.as_str())];
    let stream = call(request("GET", "/api/events", &with_cookie))
        .await
        .unwrap();
    assert_eq!(
        stream.status(),
        StatusCode::OK,
        "the cookie opens the stream"
    );
    drop(stream);
    let forged = [(header::COOKIE, "pour_session=00ff")];
    let stream = call(request("GET", "/api/events", &forged)).await.unwrap();
    assert_eq!(stream.status(), StatusCode::UNAUTHORIZED, "a forged cookie");
    let from_elsewhere = [
        (header::AUTHORIZATION, "Bearer o-token"),
        (header::ORIGIN, "https://evil.example"),
    ];
    let csrf = call(request("POST", "/api/session", &from_elsewhere))
        .await
        .unwrap();
    assert_eq!(
        csrf.status(),
        StatusCode::FORBIDDEN,
        "another origin's sign-in"
    );
    let out = call(request("DELETE", "/api/session", &with_cookie))
        .await
        .unwrap();
    assert_eq!(out.status(), StatusCode::NO_CONTENT);
    let stream = call(request("GET", "/api/events", &with_cookie))
        .await
        .unwrap();
    assert_eq!(stream.status(), StatusCode::UNAUTHORIZED, "signed out");
}
