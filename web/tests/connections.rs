//! The gateway's TCP side (issue 26, point 11), on a real socket: a client
//! that trickles a request's head, or holds a connection idle, is cut after
//! the header timeout while others are served; connections beyond the cap
//! are closed at accept.

use std::sync::Arc;
use std::time::{Duration, Instant};

use pour_web::api::{AppState, HttpConfig, router};
use pour_web::auth::{Auth, RateLimiter};
use pour_web::link::Link;
use pour_web::serve::{ConnectionLimits, serve};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const HEADER_TIMEOUT: Duration = Duration::from_millis(500);

async fn gateway(max_connections: usize) -> (std::net::SocketAddr, pour_zenoh::zenoh::Session) {
    let (session, other) = pour_zenoh::loopback_pair().await.unwrap();
    let state = Arc::new(AppState {
        link: Link::start(session, "lab").await.unwrap(),
        auth: Auth::open(),
        limiter: RateLimiter::new(10, 5.0),
    });
    let app = router(state, &HttpConfig::default());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let limits = ConnectionLimits {
        header_timeout: HEADER_TIMEOUT,
        max_connections,
    };
    tokio::spawn(serve(listener, app, limits, std::future::pending()));
    (addr, other)
}

/// Reads until the server closes; the time it took and what it sent.
async fn until_closed(s: &mut TcpStream, within: Duration) -> (Duration, String) {
    let t = Instant::now();
    let mut got = Vec::new();
    let _ = tokio::time::timeout(within, s.read_to_end(&mut got)).await;
    (t.elapsed(), String::from_utf8_lossy(&got).into_owned())
}

/// One whole request: its status line.
async fn get(addr: std::net::SocketAddr, path: &str) -> String {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!("GET {path} HTTP/1.1\r\nhost: x\r\nconnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let (_, reply) = until_closed(&mut s, Duration::from_secs(5)).await;
    reply.lines().next().unwrap_or_default().to_owned()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_trickled_head_and_an_idle_socket_are_cut_while_others_are_served() {
    let (addr, _z) = gateway(64).await;
    let mut idle = TcpStream::connect(addr).await.unwrap();
    let mut slow = TcpStream::connect(addr).await.unwrap();
    let started = Instant::now();
    let trickle = tokio::spawn(async move {
        for b in b"GET /api/cells HTTP/1.1\r\nhost: x\r\nx-slow: "
            .iter()
            .cycle()
        {
            if slow.write_all(&[*b]).await.is_err() {
                return started.elapsed();
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        unreachable!()
    });
    assert_eq!(
        get(addr, "/api/cells").await,
        "HTTP/1.1 200 OK",
        "served meanwhile"
    );
    let (idle_for, _) = until_closed(&mut idle, Duration::from_secs(5)).await;
    let trickled_for = tokio::time::timeout(Duration::from_secs(5), trickle)
        .await
        .expect("the trickling client was never cut")
        .unwrap();
    println!("idle socket cut after {idle_for:?}, trickled head after {trickled_for:?}");
    let bound = HEADER_TIMEOUT + Duration::from_millis(500);
    assert!(idle_for < bound, "{idle_for:?}");
    assert!(
        trickled_for < bound + Duration::from_millis(200),
        "{trickled_for:?}"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn connections_beyond_the_cap_are_closed_at_accept() {
    let (addr, _z) = gateway(4).await;
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(TcpStream::connect(addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut extra = TcpStream::connect(addr).await.unwrap();
    let (closed_after, reply) = until_closed(&mut extra, Duration::from_secs(2)).await;
    assert!(
        reply.is_empty() && closed_after < HEADER_TIMEOUT,
        "{closed_after:?} {reply:?}"
    );
    drop(held);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        get(addr, "/api/cells").await,
        "HTTP/1.1 200 OK",
        "slots freed"
    );
}
