//! The Foxglove bridge's front door: the port clients connect to, in front
//! of the `foxglove` crate's server (which listens on a loopback port of its
//! own). It bounds what the crate does not: the number of clients, and the
//! time and bytes a client may take to send its handshake. It also lets
//! clients that offer only the protocol's old subprotocol name,
//! `foxglove.websocket.v1` (older Foxglove Studio, Lichtblick, the
//! `@foxglove/ws-protocol` and Python `foxglove-websocket` clients), speak
//! the same v1 protocol, which the crate knows only as `foxglove.sdk.v1`:
//! the name is translated in the handshake, and the bytes after it pass
//! through untouched.
//!
//! The handshake's rewriting is sans-IO ([`translate_request`],
//! [`translate_response`]); [`serve`] is the shell.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::Semaphore;

use super::BridgeStats;

/// Clients connected at once; a further one gets HTTP 503.
pub const MAX_CLIENTS: usize = 32;
/// The time a client has to send its whole handshake request.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// The largest handshake head accepted (request or the server's response).
pub const MAX_HEAD: usize = 16 * 1024;

/// The protocol's v1 under its current name, which the server speaks.
pub const SUBPROTOCOL: &str = "foxglove.sdk.v1";
/// The same protocol under its first name.
pub const LEGACY_SUBPROTOCOL: &str = "foxglove.websocket.v1";
const CURRENT: [&str; 2] = ["foxglove.sdk.v1", "foxglove.sdk.v1.1"];
const PROTOCOL_HEADER: &str = "sec-websocket-protocol";

/// A handshake request as it goes on to the server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    pub head: Vec<u8>,
    /// The client offered only the old name: the answer must use it.
    pub legacy: bool,
}

/// Why a client was turned away before reaching the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Full,
    Timeout,
    TooLarge,
    Malformed,
}

impl Refusal {
    /// The HTTP answer, closing the connection.
    pub fn response(self) -> &'static [u8] {
        match self {
            Refusal::Full => b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nContent-Length: 26\r\nConnection: close\r\n\r\ntoo many Foxglove clients\n",
            Refusal::Timeout => b"HTTP/1.1 408 Request Timeout\r\nContent-Type: text/plain\r\nContent-Length: 19\r\nConnection: close\r\n\r\nhandshake too slow\n",
            Refusal::TooLarge => b"HTTP/1.1 431 Request Header Fields Too Large\r\nContent-Type: text/plain\r\nContent-Length: 20\r\nConnection: close\r\n\r\nhandshake too large\n",
            Refusal::Malformed => b"HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain\r\nContent-Length: 20\r\nConnection: close\r\n\r\nmalformed handshake\n",
        }
    }
}

/// Where an HTTP head ends (the index after its blank line), if it has.
pub fn head_end(buf: &[u8]) -> Option<usize> {
    buf.windows(4).position(|w| w == b"\r\n\r\n").map(|i| i + 4)
}

/// The subprotocols offered in a head's `Sec-WebSocket-Protocol` lines.
fn offered(lines: &[&str]) -> Vec<String> {
    lines
        .iter()
        .filter_map(|l| header_value(l, PROTOCOL_HEADER))
        .flat_map(|v| v.split(',').map(|t| t.trim().to_owned()))
        .filter(|t| !t.is_empty())
        .collect()
}

fn header_value<'a>(line: &'a str, name: &str) -> Option<&'a str> {
    let (n, v) = line.split_once(':')?;
    n.trim().eq_ignore_ascii_case(name).then(|| v.trim())
}

fn split_head(head: &[u8]) -> Result<Vec<&str>, Refusal> {
    let text = std::str::from_utf8(head).map_err(|_| Refusal::Malformed)?;
    let body = text.strip_suffix("\r\n\r\n").ok_or(Refusal::Malformed)?;
    Ok(body.split("\r\n").collect())
}

fn join_head(lines: &[String]) -> Vec<u8> {
    let mut out = lines.join("\r\n").into_bytes();
    out.extend_from_slice(b"\r\n\r\n");
    out
}

/// The client's request head as the server is to see it: unchanged unless
/// it offers the old name and no current one, which then becomes
/// [`SUBPROTOCOL`].
pub fn translate_request(head: &[u8]) -> Result<Request, Refusal> {
    let lines = split_head(head)?;
    let offers = offered(&lines);
    let current = offers.iter().any(|o| CURRENT.contains(&o.as_str()));
    if current || !offers.iter().any(|o| o == LEGACY_SUBPROTOCOL) {
        return Ok(Request {
            head: head.to_vec(),
            legacy: false,
        });
    }
    let mut out: Vec<String> = lines
        .iter()
        .filter(|l| header_value(l, PROTOCOL_HEADER).is_none())
        .map(|l| (*l).to_owned())
        .collect();
    out.push(format!("Sec-WebSocket-Protocol: {SUBPROTOCOL}"));
    Ok(Request {
        head: join_head(&out),
        legacy: true,
    })
}

/// The server's response head as the client is to see it: with the old
/// name in place of [`SUBPROTOCOL`] when the client offered only that.
pub fn translate_response(head: &[u8], legacy: bool) -> Result<Vec<u8>, Refusal> {
    if !legacy {
        return Ok(head.to_vec());
    }
    let lines = split_head(head)?;
    let out: Vec<String> = lines
        .iter()
        .map(|l| match header_value(l, PROTOCOL_HEADER) {
            Some(SUBPROTOCOL) => format!("Sec-WebSocket-Protocol: {LEGACY_SUBPROTOCOL}"),
            _ => (*l).to_owned(),
        })
        .collect();
    Ok(join_head(&out))
}

/// Reads a head (and whatever came after it in the same reads).
async fn read_head<R: AsyncRead + Unpin>(r: &mut R) -> Result<(Vec<u8>, Vec<u8>), Refusal> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        let n = r.read(&mut chunk).await.map_err(|_| Refusal::Malformed)?;
        if n == 0 {
            return Err(Refusal::Malformed);
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(end) = head_end(&buf) {
            let rest = buf.split_off(end);
            return Ok((buf, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(Refusal::TooLarge);
        }
    }
}

/// Accepts clients at `listener` and passes them to the server at `inner`.
pub async fn serve(listener: TcpListener, inner: SocketAddr, stats: Arc<BridgeStats>) {
    let slots = Arc::new(Semaphore::new(MAX_CLIENTS));
    loop {
        let Ok((mut client, peer)) = listener.accept().await else {
            // Out of descriptors, say: give the system a moment.
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            stats.refused_clients.fetch_add(1, Ordering::Relaxed);
            tokio::spawn(async move {
                let answer = client.write_all(Refusal::Full.response());
                let _ = tokio::time::timeout(HANDSHAKE_TIMEOUT, answer).await;
            });
            continue;
        };
        let stats = stats.clone();
        tokio::spawn(async move {
            if let Err(refusal) = pass(&mut client, inner).await {
                stats.refused_handshakes.fetch_add(1, Ordering::Relaxed);
                tracing::debug!("Foxglove: {peer} turned away: {refusal:?}");
                let answer = client.write_all(refusal.response());
                let _ = tokio::time::timeout(HANDSHAKE_TIMEOUT, answer).await;
            }
            drop(slot);
        });
    }
}

/// One client's connection: its handshake, then the bytes both ways.
async fn pass(client: &mut TcpStream, inner: SocketAddr) -> Result<(), Refusal> {
    let _ = client.set_nodelay(true);
    let (head, early) = tokio::time::timeout(HANDSHAKE_TIMEOUT, read_head(client))
        .await
        .map_err(|_| Refusal::Timeout)??;
    let request = translate_request(&head)?;
    let answered = async {
        let mut server = TcpStream::connect(inner).await.ok()?;
        let _ = server.set_nodelay(true);
        server.write_all(&request.head).await.ok()?;
        server.write_all(&early).await.ok()?;
        let (head, rest) = read_head(&mut server).await.ok()?;
        Some((server, head, rest))
    };
    let Some((mut server, head, rest)) = tokio::time::timeout(HANDSHAKE_TIMEOUT, answered)
        .await
        .ok()
        .flatten()
    else {
        // The server is our own: say nothing more than closing.
        return Ok(());
    };
    let head = translate_response(&head, request.legacy)?;
    if client.write_all(&head).await.is_err() || client.write_all(&rest).await.is_err() {
        return Ok(());
    }
    let _ = tokio::io::copy_bidirectional(client, &mut server).await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const UPGRADE: &str = "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n";

    fn request(protocols: &[&str]) -> Vec<u8> {
        let mut h = UPGRADE.to_owned();
        for p in protocols {
            h.push_str(&format!("Sec-WebSocket-Protocol: {p}\r\n"));
        }
        h.push_str("\r\n");
        h.into_bytes()
    }

    fn protocols_of(head: &[u8]) -> Vec<String> {
        offered(&split_head(head).unwrap())
    }

    #[test]
    fn the_old_name_alone_is_asked_under_the_new_one_and_answered_under_the_old() {
        let r = translate_request(&request(&["foxglove.websocket.v1"])).unwrap();
        assert!(r.legacy);
        assert_eq!(protocols_of(&r.head), ["foxglove.sdk.v1"]);
        // Everything else is kept, in order.
        let text = String::from_utf8(r.head.clone()).unwrap();
        assert!(text.starts_with(UPGRADE), "{text}");
        let answer = b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
        let back = translate_response(answer, r.legacy).unwrap();
        assert_eq!(protocols_of(&back), ["foxglove.websocket.v1"]);
        assert!(
            String::from_utf8(back)
                .unwrap()
                .contains("Upgrade: websocket")
        );
    }

    #[test]
    fn a_client_offering_a_current_name_or_none_of_ours_is_passed_as_it_is() {
        for offers in [
            vec!["foxglove.sdk.v1"],
            vec!["foxglove.websocket.v1, foxglove.sdk.v1.1"],
            vec!["foxglove.websocket.v1", "foxglove.sdk.v1"],
            vec!["something.else"],
            vec![],
        ] {
            let head = request(&offers);
            let r = translate_request(&head).unwrap();
            assert!(!r.legacy, "{offers:?}");
            assert_eq!(r.head, head, "{offers:?}");
            let answer = b"HTTP/1.1 400 Bad Request\r\n\r\n";
            assert_eq!(translate_response(answer, false).unwrap(), answer);
        }
    }

    #[test]
    fn the_old_name_is_found_in_any_case_and_among_others() {
        let head = request(&["x.y, Foxglove.Websocket.V1"]);
        assert!(!translate_request(&head).unwrap().legacy, "names are exact");
        let head = b"GET / HTTP/1.1\r\nSEC-WEBSOCKET-PROTOCOL: x.y,foxglove.websocket.v1\r\n\r\n";
        let r = translate_request(head).unwrap();
        assert!(r.legacy);
        assert_eq!(protocols_of(&r.head), ["foxglove.sdk.v1"]);
    }

    #[test]
    fn a_head_that_is_not_text_or_not_ended_is_refused() {
        assert_eq!(
            translate_request(b"GET / HTTP/1.1\r\n\xff\xfe\r\n\r\n"),
            Err(Refusal::Malformed)
        );
        assert_eq!(
            translate_request(b"GET / HTTP/1.1\r\n"),
            Err(Refusal::Malformed)
        );
        assert_eq!(head_end(b"GET / HTTP/1.1\r\n\r\nabc"), Some(18));
        assert_eq!(head_end(b"GET / HTTP/1.1\r\n"), None);
        for r in [
            Refusal::Full,
            Refusal::Timeout,
            Refusal::TooLarge,
            Refusal::Malformed,
        ] {
            let text = std::str::from_utf8(r.response()).unwrap();
            let (head, body) = text.split_once("\r\n\r\n").unwrap();
            assert!(
                head.contains(&format!("Content-Length: {}", body.len())),
                "{text}"
            );
        }
    }
}
