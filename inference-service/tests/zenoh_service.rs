//! The service over Zenoh on loopback: a simulated cell publishes in real
//! time; estimates come back on the cell's key, targets and commands are
//! answered through the queryables, bad payloads are counted and survived,
//! and a sensor stall during a pour makes the service stop the robot.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{
    CellInfo, CommandKind, HeightEstimate, PourCommand, PourState, Target, TargetReply,
    TargetRequest, target,
};
use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::wire::{WireEncoder, WireMessage};
use pour_zenoh::now_ns;
use pour_zenoh::zenoh::Session;
use pour_zenoh::{decode, encode};
use prost::Message;

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx")
}

async fn pair() -> (Session, Session) {
    let (s1, s2) = pour_zenoh::loopback_pair().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    (s1, s2)
}

async fn query<M: Message, R: Message + Default>(s: &Session, key: &str, req: &M) -> R {
    let replies = s
        .get(key)
        .payload(encode(req))
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a reply");
    let sample = reply.result().expect("an ok reply");
    decode::<R>(key, sample.payload()).unwrap()
}

/// Publishes `seconds` of a simulated cell in real time (timestamps from now).
async fn publish_cell(s: &Session, cell: &CellId, seconds: f64) {
    let c = Container::builtin(1).unwrap();
    let scenario = Scenario::new(c, 5);
    let mic = scenario.mic_rate_hz;
    let mut sim = Cell::new(scenario).unwrap();
    let mut enc = WireEncoder::new(mic, now_ns()).unwrap();
    let mut out = StepOutput::default();
    let started = Instant::now();
    while sim.time_s() < seconds {
        sim.step(0.001, &mut out);
        let mut msgs = Vec::new();
        enc.encode(&out, |m| msgs.push(m)).unwrap();
        for m in msgs {
            let (key, bytes) = match &m {
                WireMessage::Audio(a) => (cell.stream(Stream::Audio), a.encode_to_vec()),
                WireMessage::Ft(f) => (cell.stream(Stream::Ft), f.encode_to_vec()),
                WireMessage::Scale(x) => (cell.stream(Stream::Scale), x.encode_to_vec()),
                WireMessage::Truth(_) => continue,
            };
            s.put(&key, bytes).await.unwrap();
        }
        let ahead = sim.time_s() - started.elapsed().as_secs_f64();
        if ahead > 0.004 {
            tokio::time::sleep(Duration::from_secs_f64(ahead)).await;
        }
    }
}

async fn http_get(addr: std::net::SocketAddr, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut sock = tokio::net::TcpStream::connect(addr).await.unwrap();
    let req = format!("GET {path} HTTP/1.1\r\nhost: test\r\n\r\n");
    sock.write_all(req.as_bytes()).await.unwrap();
    let mut out = String::new();
    sock.read_to_string(&mut out).await.unwrap();
    out
}

#[tokio::test(flavor = "multi_thread")]
async fn estimates_targets_bad_input_and_a_stall_over_zenoh() {
    let (svc_session, cell_session) = pair().await;
    let cell = CellId::new("lab", "c1").unwrap();
    // The cell's agents describe it.
    let info = CellInfo {
        site: "lab".into(),
        cell: "c1".into(),
        container: Some(Container::builtin(1).unwrap().to_spec()),
        ..CellInfo::default()
    };
    let info_q = cell_session
        .declare_queryable(cell.queryable(Queryable::Info))
        .await
        .unwrap();
    tokio::spawn(async move {
        while let Ok(q) = info_q.recv_async().await {
            let _ = q.reply(q.key_expr().clone(), info.encode_to_vec()).await;
        }
    });
    let cfg = ServiceConfig {
        site: Some("lab".into()),
        model: model(),
        ..ServiceConfig::default()
    };
    let svc = service::start(svc_session, cfg)
        .await
        .expect("the service starts");

    let estimates: Arc<Mutex<Vec<HeightEstimate>>> = Arc::default();
    let est2 = estimates.clone();
    let key = cell.stream(Stream::EstHeight);
    let _sub = cell_session
        .declare_subscriber(&key)
        .callback(move |s| {
            if let Ok(e) = decode::<HeightEstimate>("est", s.payload()) {
                est2.lock().unwrap().push(e);
            }
        })
        .await
        .unwrap();
    let commands: Arc<Mutex<Vec<(i64, PourCommand)>>> = Arc::default();
    let cmd2 = commands.clone();
    let _cmd_sub = cell_session
        .declare_subscriber(cell.stream(Stream::Cmd))
        .callback(move |s| {
            if let Ok(c) = decode::<PourCommand>("cmd", s.payload()) {
                cmd2.lock().unwrap().push((now_ns(), c));
            }
        })
        .await
        .unwrap();

    publish_cell(&cell_session, &cell, 2.0).await;
    // Garbage on the audio key: counted, not fatal.
    cell_session
        .put(cell.stream(Stream::Audio), vec![0xffu8; 7])
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    {
        let e = estimates.lock().unwrap();
        assert!(e.len() > 80, "{} estimates in 2 s", e.len());
        // A new cell's first half second is held while it proves itself
        // (`ingest::probation`), so those estimates come that much later.
        let first = e[0].acquisition_time_ns;
        let lat: Vec<i64> = e
            .iter()
            .filter(|x| x.acquisition_time_ns > first + 500_000_000)
            .map(|x| x.published_time_ns - x.acquisition_time_ns)
            .collect();
        assert!(
            lat.len() > 50 && lat.iter().all(|l| *l >= 0 && *l < 200_000_000),
            "latencies {lat:?}"
        );
        let held = e[0].published_time_ns - e[0].acquisition_time_ns;
        assert!(held < 700_000_000, "the first estimate {held} ns late");
        // The container came from the info queryable: volumes are published.
        assert!(e.last().unwrap().volume_ml.is_some());
    }

    // Targets: refused with a reason, then accepted in ml through the container.
    let target_key = cell.queryable(Queryable::Target);
    let bad = TargetRequest {
        target: Some(Target {
            value: Some(target::Value::HAirMm(f32::NAN)),
        }),
        start: false,
    };
    let r: TargetReply = query(&cell_session, &target_key, &bad).await;
    assert!(!r.accepted && r.error.contains("finite"), "{r:?}");
    let too_big = TargetRequest {
        target: Some(Target {
            value: Some(target::Value::VolumeMl(5000.0)),
        }),
        start: false,
    };
    let r: TargetReply = query(&cell_session, &target_key, &too_big).await;
    assert!(!r.accepted && r.error.contains("outside"), "{r:?}");
    let ok = TargetRequest {
        target: Some(Target {
            value: Some(target::Value::VolumeMl(200.0)),
        }),
        start: false,
    };
    let r: TargetReply = query(&cell_session, &target_key, &ok).await;
    assert!(r.accepted, "{r:?}");
    assert!(r.target_h_air_mm > 10.0 && r.target_h_air_mm < 127.0);
    assert_eq!(r.state, PourState::Armed as i32);

    // Start through the control queryable while no data flows: the service
    // heartbeats, then sees the stall and stops the robot.
    let start = PourCommand {
        kind: CommandKind::Start as i32,
        ..PourCommand::default()
    };
    let started_at = now_ns();
    let r: TargetReply = query(&cell_session, &cell.queryable(Queryable::Control), &start).await;
    assert!(r.accepted, "{r:?}");
    tokio::time::sleep(Duration::from_millis(600)).await;
    {
        let c = commands.lock().unwrap();
        let kinds: Vec<i32> = c.iter().map(|(_, c)| c.kind).collect();
        assert_eq!(
            kinds.first(),
            Some(&(CommandKind::Start as i32)),
            "{kinds:?}"
        );
        let stop = c
            .iter()
            .find(|(_, c)| c.kind == CommandKind::Stop as i32)
            .expect("a stop");
        assert!(
            stop.0 - started_at < 400_000_000,
            "stop after {} ms",
            (stop.0 - started_at) / 1_000_000
        );
    }
    // A bad command is refused by name.
    let bogus = PourCommand {
        kind: 42,
        ..PourCommand::default()
    };
    let r: TargetReply = query(&cell_session, &cell.queryable(Queryable::Control), &bogus).await;
    assert!(!r.accepted, "{r:?}");

    // Counters: the garbage was counted as malformed.
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let snap = svc.snapshot.lock().unwrap().clone();
    let c1 = snap
        .cells
        .iter()
        .find(|c| c.cell == "lab/c1")
        .expect("cell in stats");
    assert_eq!(c1.malformed, 1, "{c1:?}");
    assert!(c1.latency_p99_ms.unwrap() < 200.0);
    assert!(
        snap.prometheus()
            .contains("pour_malformed_total{cell=\"lab/c1\"} 1")
    );
    // The same counters over HTTP, as Prometheus scrapes them.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let server = tokio::spawn(pour_inference::metrics::serve(
        listener,
        svc.snapshot.clone(),
    ));
    let scrape = http_get(addr, "/metrics").await;
    assert!(scrape.starts_with("HTTP/1.1 200"), "{scrape}");
    assert!(
        scrape.contains("pour_malformed_total{cell=\"lab/c1\"} 1"),
        "{scrape}"
    );
    assert!(scrape.contains("pour_latency_ms{cell=\"lab/c1\",quantile=\"0.99\"}"));
    assert!(http_get(addr, "/nope").await.starts_with("HTTP/1.1 404"));
    server.abort();
    // The faulted pour was logged.
    let rows = svc
        .log
        .lock()
        .unwrap()
        .query(Some("lab/c1"), 0, i64::MAX, 10)
        .unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].outcome, "fault");
    // The same row through the pour-history queryable, as the gateway asks.
    let key = format!(
        "{}?cell=lab/c1;limit=5",
        pour_proto::keys::service_pours("lab").unwrap()
    );
    let replies = cell_session
        .get(&key)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a pour-history reply");
    let body = reply.result().unwrap().payload().to_bytes().to_vec();
    let json: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(json[0]["outcome"], "fault", "{json}");
    assert_eq!(json[0]["cell"], "lab/c1");
    let bad = format!(
        "{}?limit=many",
        pour_proto::keys::service_pours("lab").unwrap()
    );
    let replies = cell_session
        .get(&bad)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a reply");
    let body = reply.result().unwrap().payload().to_bytes().to_vec();
    let json: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(json["error"].as_str().unwrap().contains("limit"), "{json}");
}
