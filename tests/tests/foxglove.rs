//! Foxglove live: the real `pour-web --foxglove` beside a simulated cell, an
//! inference worker and the autopilot, read by an independent client of the
//! Foxglove WebSocket protocol (`tests/python/foxglove_client.py`: PyPI
//! websockets and protobuf, decoding with the schema the server advertised).
//! The client sees the cells' channels advertised, decodes
//! `pour.v1.HeightEstimate` at the rate Zenoh carries them, and a client's
//! malformed messages do not bring the server down. A key is subscribed on
//! Zenoh only while a client subscribes: Zenoh's matching status of a
//! publisher on a key nothing else subscribes to says so.

use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use pour_e2e::{Child, CommandKeys, client_of, repo, router_here, spawn_sim, wait_for};
use pour_proto::keys::{CellId, Stream};
use pour_web::foxglove::plan::spectrogram_topic;
use pour_web::foxglove::waterfall;
use serde_json::Value;

/// Seconds the client stays subscribed.
const LISTEN_S: f64 = 10.0;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn unix_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

async fn python(args: &[&str]) -> Value {
    let pythonpath = std::env::var("POUR_PYTHONPATH")
        .expect("POUR_PYTHONPATH (scripts/setup-python.sh, set by make test)");
    let out = tokio::process::Command::new("python3")
        .arg(repo().join("tests/python/foxglove_client.py"))
        .args(args)
        .env("PYTHONPATH", pythonpath)
        .output()
        .await
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the Foxglove client {args:?}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("one JSON report")
}

#[tokio::test(flavor = "multi_thread")]
async fn a_foxglove_client_decodes_live_estimates_at_the_zenoh_rate() {
    let (router, endpoint) = router_here().await;
    let client = client_of(&endpoint);
    let keys = CommandKeys::new("lab", &["f1"]);
    let _worker = Child::spawn(
        "pour-inference",
        &[&client[..], &["--site", "lab"], &keys.args()].concat(),
    );
    let fox = format!("127.0.0.1:{}", free_port());
    let http = format!("127.0.0.1:{}", free_port());
    let mut web = Child::spawn(
        "pour-web",
        &[
            &client[..],
            &["--site", "lab", "--http", &http, "--foxglove", &fox],
        ]
        .concat(),
    );
    let _sim = spawn_sim(&endpoint, &keys, &["f1"], "1");
    let (tx, _ended) = tokio::sync::mpsc::unbounded_channel();
    let _pilot = pour_e2e::brisk_pilot(&router, tx).await;

    // A cell only a token speaks for: nothing but the bridge would ever
    // subscribe to its commands.
    let ghost = CellId::new("lab", "ghost").unwrap();
    let _token = router
        .liveliness()
        .declare_token(ghost.liveliness("test").unwrap())
        .await
        .unwrap();
    let ghost_cmd = router
        .declare_publisher(ghost.stream(Stream::Cmd))
        .await
        .unwrap();
    let matching = || async {
        ghost_cmd
            .matching_status()
            .await
            .map(|m| m.matching())
            .unwrap_or(true)
    };

    // The live rate as Zenoh carries it, arrival by arrival.
    let f1 = CellId::new("lab", "f1").unwrap();
    let arrivals = Arc::new(Mutex::new(Vec::<f64>::new()));
    let a = arrivals.clone();
    let _est = router
        .declare_subscriber(f1.stream(Stream::EstHeight))
        .callback(move |_| {
            if let Ok(mut a) = a.lock() {
                a.push(unix_s());
            }
        })
        .await
        .unwrap();
    wait_for(Duration::from_secs(90), || {
        (arrivals.lock().ok()?.len() > 100).then_some(())
    })
    .await
    .expect("estimates of lab/f1 on Zenoh");

    // Malformed messages first; the server tells the client and goes on.
    let url = format!("ws://{fox}");
    let junk = python(&["garbage", &url]).await;
    println!("malformed client: {junk}");
    assert_eq!(junk["subprotocol"], "foxglove.sdk.v1", "{junk}");
    assert!(
        junk["statuses"].as_array().is_some_and(|s| s.len() >= 5),
        "{junk}"
    );
    assert!(
        !matching().await,
        "a Zenoh subscriber before any subscription"
    );

    // A client subscribed for LISTEN_S; the ghost's command key is matched
    // on Zenoh while it is, and only then.
    // It offers only the protocol's old name, as older Foxglove and
    // Lichtblick builds do.
    let est_topic = f1.stream(Stream::EstHeight);
    let cmd_topic = ghost.stream(Stream::Cmd);
    let spectrogram = spectrogram_topic(&f1);
    let listen = LISTEN_S.to_string();
    let legacy = "foxglove.websocket.v1";
    let args = [
        "subscribe",
        &url,
        legacy,
        &listen,
        &est_topic,
        &cmd_topic,
        &spectrogram,
    ];
    let run = python(&args);
    let watch = async {
        let mut seen = false;
        for _ in 0..(LISTEN_S as u64 * 10) {
            seen |= matching().await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        seen
    };
    let (report, matched_while_subscribed) = tokio::join!(run, watch);
    println!("subscribed client: {report}");
    assert!(
        matched_while_subscribed,
        "no Zenoh subscriber while subscribed"
    );
    let mut gone = false;
    for _ in 0..50 {
        if !matching().await {
            gone = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(gone, "the Zenoh subscriber outlived the client");
    assert!(
        web.0.try_wait().is_ok_and(|s| s.is_none()),
        "pour-web exited"
    );

    // Advertised: every stream of both cells, protobuf with its schema.
    assert_eq!(report["subprotocol"], legacy);
    let topics: Vec<&str> = report["advertised_topics"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for cell in [&f1, &ghost] {
        for s in Stream::ALL {
            assert!(topics.contains(&cell.stream(s).as_str()), "{topics:?}");
        }
        assert!(topics.contains(&spectrogram_topic(cell).as_str()));
    }
    assert_eq!(report["not_protobuf"], serde_json::json!([]), "{report}");

    // Decoded estimates, at the live rate.
    let est = &report["topics"][est_topic.as_str()];
    assert_eq!(est["schema_name"], "pour.v1.HeightEstimate");
    assert_eq!(est["undecodable"], 0);
    assert_eq!(est["stamps_ordered"], true);
    let count = est["count"].as_u64().unwrap();
    assert!(count as f64 >= 20.0 * LISTEN_S, "{count} estimates");
    // None lost on the way: as many as the estimates' sequence numbers span.
    let (s0, s1) = (
        est["first"]["sequence"].as_u64().unwrap(),
        est["last"]["sequence"].as_u64().unwrap(),
    );
    if s1 > s0 {
        assert!(
            count as f64 >= 0.95 * (s1 - s0 + 1) as f64,
            "{count} of {s0}..={s1}"
        );
    }
    let h = est["last"]["h_air_mm"].as_f64().unwrap();
    assert!((0.0..=300.0).contains(&h), "{est}");
    assert!(!est["last"]["model_id"].as_str().unwrap().is_empty());
    let (first, last) = (
        est["first_rx"].as_f64().unwrap(),
        est["last_rx"].as_f64().unwrap(),
    );
    let on_zenoh = arrivals
        .lock()
        .unwrap()
        .iter()
        .filter(|t| (first..=last).contains(*t))
        .count();
    let zenoh_hz = (on_zenoh.saturating_sub(1)) as f64 / (last - first);
    let foxglove_hz = est["rate_hz"].as_f64().unwrap();
    println!(
        "advertised {} channels; {count} HeightEstimate over {:.2} s: {foxglove_hz:.2} Hz on Foxglove, \
         {zenoh_hz:.2} Hz on Zenoh ({on_zenoh} samples), subprotocol {legacy}",
        report["advertised"],
        last - first,
    );
    assert!(
        (foxglove_hz - zenoh_hz).abs() <= 0.2 * zenoh_hz,
        "{foxglove_hz} Hz on Foxglove, {zenoh_hz} Hz on Zenoh"
    );

    // The spectrogram: images the Image panel draws, at their rate, not black.
    let sp = &report["topics"][spectrogram.as_str()];
    assert_eq!(sp["schema_name"], "foxglove.RawImage", "{sp}");
    assert_eq!(sp["undecodable"], 0, "{sp}");
    let img = &sp["last"];
    assert_eq!(img["encoding"], "rgb8", "{sp}");
    let (w, h) = (waterfall::WIDTH as u64, pour_web::signals::BINS as u64);
    assert_eq!(
        (img["width"].as_u64(), img["height"].as_u64()),
        (Some(w), Some(h))
    );
    assert_eq!(img["data_len"].as_u64(), Some(w * h * 3), "{sp}");
    assert!(
        img["data_max"].as_u64() > Some(100),
        "a black spectrogram: {sp}"
    );
    let rate = sp["rate_hz"].as_f64().unwrap();
    println!(
        "spectrogram: {} images of {w}x{h}, {rate:.2} a second",
        sp["count"]
    );
    assert!(
        (rate - waterfall::IMAGES_PER_S).abs() <= 0.25 * waterfall::IMAGES_PER_S,
        "{rate} images a second"
    );
}
