//! The Foxglove bridge in process, over two loopback Zenoh sessions and a
//! plain WebSocket client: its counters show a key subscribed only while a
//! client subscribes, payloads passed on byte for byte, malformed ones
//! dropped, and the cap on cells.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{HeightEstimate, PourStatus};
use pour_web::foxglove::{self, MAX_CELLS, StatsSnapshot};
use pour_zenoh::encode;
use serde_json::{Value, json};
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
    let mut req = format!("ws://{addr}").into_client_request().unwrap();
    req.headers_mut()
        .insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
    tokio_tungstenite::connect_async(req).await.unwrap().0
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
    until("c1 advertised", || snap().channels == 9).await;
    assert_eq!(snap().zenoh_subscriptions, 0);

    let mut ws = connect(bridge.addr).await;
    let info = next_op(&mut ws, "serverInfo").await;
    assert_eq!(info["name"], "pour-web lab");
    let adv = next_op(&mut ws, "advertise").await;
    let channels = adv["channels"].as_array().unwrap();
    assert_eq!(channels.len(), 9, "{adv}");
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
