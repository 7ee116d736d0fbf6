//! What the edge agents' Zenoh tests share.
// Every test binary compiles this module and uses part of it.
#![allow(dead_code)]

use std::sync::{Arc, Mutex};

use pour_proto::v1::{CommandKind, PourCommand};
use pour_zenoh::now_ns;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;
use pour_zenoh::{decode, encode};

/// Every sample published on `key`, decoded as `M`, in arrival order. The
/// subscriber collects for as long as it is kept; a payload that does not
/// decode fails the test with what arrived on which key.
pub async fn collect<M>(session: &Session, key: String) -> (Arc<Mutex<Vec<M>>>, Subscriber<()>)
where
    M: prost::Message + Default + Send + 'static,
{
    let got: Arc<Mutex<Vec<M>>> = Arc::default();
    let sink = got.clone();
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |s| {
            sink.lock()
                .unwrap()
                .push(decode(&key, s.payload()).unwrap())
        })
        .await
        .unwrap();
    (got, sub)
}

/// The operator's command `sequence` of pour 1, encoded, stamped now with the
/// 250 ms deadline the service gives its heartbeats.
pub fn command(kind: CommandKind, sequence: u64) -> Vec<u8> {
    let now = now_ns();
    encode(&PourCommand {
        kind: kind as i32,
        pour_id: 1,
        issued_time_ns: now,
        deadline_ns: now + 250_000_000,
        sequence,
        issuer: "test".into(),
        mac: Vec::new(),
    })
}

/// Start on the first command of a pour, heartbeats after it.
pub fn start_then_heartbeat(sequence: u64) -> Vec<u8> {
    let kind = if sequence == 1 {
        CommandKind::Start
    } else {
        CommandKind::Heartbeat
    };
    command(kind, sequence)
}
