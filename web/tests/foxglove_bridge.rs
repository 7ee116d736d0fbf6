//! The Foxglove bridge in process, over two loopback Zenoh sessions and a
//! plain WebSocket client: its counters show a key subscribed only while a
//! client subscribes, payloads passed on byte for byte, malformed ones
//! dropped, and the cap on cells; and its front door: the protocol's old
//! subprotocol name accepted, clients capped, a slow or oversized handshake
//! turned away within its bound.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{HeightEstimate, PourStatus};
use pour_web::foxglove::{self, MAX_CELLS, StatsSnapshot};
use pour_zenoh::encode;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::handshake::client::Response;
use tokio_tungstenite::tungstenite::{Message, client::IntoClientRequest};

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn connect(addr: std::net::SocketAddr) -> Ws {
    offering(addr, "foxglove.sdk.v1").await.unwrap().0
}

/// A client offering `protocol`, with the response's headers.
async fn offering(
    addr: std::net::SocketAddr,
    protocol: &str,
) -> Result<(Ws, Response), tokio_tungstenite::tungstenite::Error> {
    let mut req = format!("ws://{addr}").into_client_request().unwrap();
    req.headers_mut()
        .insert("sec-websocket-protocol", protocol.parse().unwrap());
    tokio_tungstenite::connect_async(req).await
}

/// The next JSON message with `op`, skipping others.
async fn next_op(ws: &mut Ws, op: &str) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .unwrap_or_else(|_| panic!("no {op}"))
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == op {
                return v;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_key_is_forwarded_only_while_subscribed_and_the_cells_are_capped() {
    let (bridge_side, site) = pour_zenoh::loopback_pair().await.unwrap();
    let bridge = foxglove::start(bridge_side, "lab", "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let stats = bridge.stats.clone();
    let snap = || stats.snapshot();
    let c1 = CellId::new("lab", "c1").unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    site.put(c1.stream(Stream::Status), encode(&PourStatus::default()))
        .await
        .unwrap();
    until("c1 advertised", || {
        snap().channels == foxglove::CHANNELS_PER_CELL as u64
    })
    .await;
    assert_eq!(snap().zenoh_subscriptions, 0);

    let mut ws = connect(bridge.addr).await;
    let info = next_op(&mut ws, "serverInfo").await;
    assert_eq!(info["name"], "pour-web lab");
    let adv = next_op(&mut ws, "advertise").await;
    let channels = adv["channels"].as_array().unwrap();
    assert_eq!(channels.len(), foxglove::CHANNELS_PER_CELL, "{adv}");
    let est = channels
        .iter()
        .find(|c| c["topic"] == c1.stream(Stream::EstHeight))
        .unwrap();
    assert_eq!(est["schemaName"], "pour.v1.HeightEstimate");
    assert_eq!(est["encoding"], "protobuf");
    assert_eq!(est["schemaEncoding"], "protobuf");
    until("a client", || snap().clients == 1).await;
    assert_eq!(snap().zenoh_subscriptions, 0, "nothing subscribed yet");

    let sub = json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": est["id"]}]});
    ws.send(Message::text(sub.to_string())).await.unwrap();
    until("a Zenoh subscription", || snap().zenoh_subscriptions == 1).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let sent: Vec<HeightEstimate> = (0..10)
        .map(|i| HeightEstimate {
            h_air_mm: 50.0 + i as f32,
            sequence: i,
            model_id: "m".into(),
            ..HeightEstimate::default()
        })
        .collect();
    let key = c1.stream(Stream::EstHeight);
    for (i, e) in sent.iter().enumerate() {
        site.put(&key, encode(e)).await.unwrap();
        if i == 4 {
            // Not a HeightEstimate: counted, not passed on.
            site.put(&key, vec![0xff_u8; 3]).await.unwrap();
        }
    }
    let mut got = Vec::new();
    while got.len() < sent.len() {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("message data")
            .unwrap()
            .unwrap();
        if let Message::Binary(b) = m {
            assert_eq!(b[0], 1, "opcode MessageData");
            assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
            let stamp = u64::from_le_bytes(b[5..13].try_into().unwrap());
            assert!(stamp > 1_700_000_000_000_000_000);
            got.push(<HeightEstimate as prost::Message>::decode(&b[13..]).unwrap());
        }
    }
    assert_eq!(got, sent);
    until("counted", || {
        snap().malformed == 1 && snap().forwarded == 10
    })
    .await;

    // The client goes: so does the Zenoh subscription.
    drop(ws);
    until("no Zenoh subscription", || {
        let s = snap();
        s.zenoh_subscriptions == 0 && s.clients == 0
    })
    .await;

    // Invented cells fill the table up to the cap, no further.
    for i in 0..MAX_CELLS + 20 {
        let cell = CellId::new("lab", &format!("x{i}")).unwrap();
        site.put(cell.stream(Stream::Status), encode(&PourStatus::default()))
            .await
            .unwrap();
    }
    until("the cap", || snap().cells == MAX_CELLS as u64).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let s: StatsSnapshot = snap();
    assert_eq!(s.cells, MAX_CELLS as u64, "{s:?}");
    assert_eq!(s.channels, foxglove::MAX_CHANNELS as u64, "{s:?}");
    assert_eq!(s.refused_cells + s.dropped_discovery, 21, "{s:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_door_speaks_the_old_name_caps_clients_and_bounds_handshakes() {
    use foxglove::door::{HANDSHAKE_TIMEOUT, MAX_CLIENTS, MAX_HEAD};
    let (bridge_side, _site) = pour_zenoh::loopback_pair().await.unwrap();
    let bridge = foxglove::start(bridge_side, "lab", "127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let stats = bridge.stats.clone();

    // A client that knows only `foxglove.websocket.v1` is answered with it,
    // and then speaks the protocol as any other.
    let (mut old, response) = offering(bridge.addr, "foxglove.websocket.v1")
        .await
        .unwrap();
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        "foxglove.websocket.v1"
    );
    assert_eq!(
        next_op(&mut old, "serverInfo").await["name"],
        "pour-web lab"
    );
    drop(old);
    until("the old client gone", || stats.snapshot().clients == 0).await;

    // MAX_CLIENTS at once; one more is told 503, until one leaves.
    let mut clients = Vec::new();
    for _ in 0..MAX_CLIENTS {
        let mut ws = connect(bridge.addr).await;
        next_op(&mut ws, "serverInfo").await;
        clients.push(ws);
    }
    let refused = offering(bridge.addr, "foxglove.sdk.v1").await.unwrap_err();
    assert!(refused.to_string().contains("503"), "{refused}");
    assert_eq!(stats.snapshot().refused_clients, 1);
    clients.pop();
    until("a slot free", || {
        stats.snapshot().clients as usize == MAX_CLIENTS - 1
    })
    .await;
    let mut ws = connect(bridge.addr).await;
    next_op(&mut ws, "serverInfo").await;
    drop(clients);
    drop(ws);
    until("all gone", || stats.snapshot().clients == 0).await;

    // A handshake never finished is answered 408 within its bound, and
    // one that never ends is answered 431 once it passes MAX_HEAD.
    let mut slow = tokio::net::TcpStream::connect(bridge.addr).await.unwrap();
    slow.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    let t0 = Instant::now();
    let mut answer = String::new();
    let read = slow.read_to_string(&mut answer);
    tokio::time::timeout(HANDSHAKE_TIMEOUT + Duration::from_secs(2), read)
        .await
        .expect("answered within the handshake's bound")
        .unwrap();
    let took = t0.elapsed();
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(
        took >= HANDSHAKE_TIMEOUT - Duration::from_millis(100),
        "{took:?}"
    );
    println!("a handshake never finished: answered 408 after {took:.2?}");

    let mut big = tokio::net::TcpStream::connect(bridge.addr).await.unwrap();
    let line = format!("X-Filler: {}\r\n", "a".repeat(1000));
    let mut answer = String::new();
    let flood = async {
        big.write_all(b"GET / HTTP/1.1\r\n").await.unwrap();
        for _ in 0..=MAX_HEAD / 1000 {
            if big.write_all(line.as_bytes()).await.is_err() {
                break;
            }
        }
        let _ = big.read_to_string(&mut answer).await;
    };
    tokio::time::timeout(Duration::from_secs(5), flood)
        .await
        .unwrap();
    assert!(answer.starts_with("HTTP/1.1 431"), "{answer}");
    assert_eq!(stats.snapshot().refused_handshakes, 2);
}
