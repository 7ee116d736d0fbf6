//! `pour-edge record` as a process against a simulated cell pouring over
//! Zenoh on loopback: killed with SIGKILL it loses at most the last second
//! and the file is recoverable; stopped with Ctrl-C it writes a complete
//! file. Every message decodes against the schema embedded in the file
//! (dynamically, through prost-reflect), and an independent reader (PyPI
//! `mcap` + `mcap-protobuf-support`) opens it with the same counts. Replayed
//! (`pour-edge replay`), the recording is a live cell to the inference
//! service.

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pour_edge::bridge::BridgeConfig;
use pour_edge::sim_agent;
use pour_edge::simcell::{SimCell, SimCellConfig, container};
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{AudioFrame, HeightEstimate};
use pour_recording::Recording;
use pour_zenoh::ZenohArgs;
use pour_zenoh::now_ns;
use prost_reflect::{DescriptorPool, DynamicMessage};

mod common;

fn recorder(endpoint: &str, out: &std::path::Path) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_pour-edge"))
        .args([
            "record",
            "--site",
            "lab",
            "--no-multicast-scouting",
            "--connect",
        ])
        .arg(endpoint)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("pour-edge record starts")
}

/// Every message of `path` decoded through its channel's embedded schema.
fn decode_all_dynamically(path: &std::path::Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let mut n = 0;
    for m in mcap::MessageStream::new_with_options(&bytes, options).unwrap() {
        let Ok(m) = m else { break };
        let schema = m.channel.schema.as_ref().expect("a schema");
        assert_eq!(schema.encoding, "protobuf");
        let pool = DescriptorPool::decode(&schema.data[..]).expect("a descriptor set");
        let desc = pool
            .get_message_by_name(&schema.name)
            .unwrap_or_else(|| panic!("{} in the embedded descriptors", schema.name));
        DynamicMessage::decode(desc, &m.data[..])
            .unwrap_or_else(|e| panic!("{} on {}: {e}", schema.name, m.channel.topic));
        n += 1;
    }
    n
}

#[tokio::test(flavor = "multi_thread")]
async fn a_recorder_killed_loses_at_most_a_second_and_a_stopped_one_writes_a_complete_file() {
    let endpoint = pour_zenoh::free_loopback_endpoint().unwrap();
    let session = pour_zenoh::open(&ZenohArgs {
        listen: vec![endpoint.clone()],
        ..ZenohArgs::loopback()
    })
    .await
    .unwrap();
    let id = CellId::new("lab", "c1").unwrap();
    let sim = SimCell::new(
        SimCellConfig {
            container: container("2").unwrap(),
            liquid: pour_sim::material::Liquid::WATER,
            noise: None,
            seed: 4,
            repeat_after_s: None,
            bridge: BridgeConfig::default(),
        },
        now_ns(),
    )
    .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let agent = {
        let (stop, s, id) = (stop.clone(), session.clone(), id.clone());
        std::thread::spawn(move || sim_agent::run(&s, vec![(id, sim)], &stop))
    };
    // Pour: start, then heartbeats for the whole test.
    let beats = {
        let (s, id) = (session.clone(), id.clone());
        tokio::spawn(async move {
            for seq in 1.. {
                let _ = s
                    .put(id.stream(Stream::Cmd), common::start_then_heartbeat(seq))
                    .await;
                tokio::time::sleep(Duration::from_millis(40)).await;
            }
        })
    };

    // Killed mid-recording.
    let dir = tempfile::tempdir().unwrap();
    let killed_dir = dir.path().join("killed");
    let mut child = recorder(&endpoint, &killed_dir);
    tokio::time::sleep(Duration::from_secs(4)).await;
    child.kill().unwrap();
    let killed_at = now_ns();
    let _ = child.wait();
    let file = std::fs::read_dir(&killed_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a file was begun");
    assert!(Recording::read(&file).is_err(), "no summary: not complete");
    let r = Recording::recover(&file).expect("recoverable");
    let cell = &r.cells[&id];
    let last = cell.times_ns.values().flatten().max().copied().unwrap() as i64;
    let lost_ms = (killed_at - last) / 1_000_000;
    println!(
        "killed: {} audio, {} ft, {} truth, {} cmd kept; last message {lost_ms} ms before the kill",
        cell.audio.len(),
        cell.ft.len(),
        cell.truth.len(),
        cell.commands.len()
    );
    assert!(lost_ms <= 1000, "lost {lost_ms} ms");
    assert!(cell.audio.len() > 100 && cell.ft.len() > 100 && !cell.commands.is_empty());
    assert!(decode_all_dynamically(&file) > 300);

    // Stopped with Ctrl-C: a complete file, read by the strict reader and by Python.
    let done_dir = dir.path().join("done");
    let child = recorder(&endpoint, &done_dir);
    tokio::time::sleep(Duration::from_secs(2)).await;
    let t = Instant::now();
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    println!("stopped in {} ms", t.elapsed().as_millis());
    let printed = String::from_utf8_lossy(&out.stdout);
    let file = std::path::PathBuf::from(printed.lines().next().expect("the file's path"));
    let r = Recording::read(&file).expect("a complete file");
    let cell = &r.cells[&id];
    let n = decode_all_dynamically(&file);
    let counts: usize = cell.times_ns.values().map(Vec::len).sum();
    assert_eq!(n, counts);

    let pythonpath = std::env::var("POUR_PYTHONPATH")
        .expect("POUR_PYTHONPATH (scripts/setup-python.sh, set by make test)");
    let py = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/python/read_mcap.py"
        ))
        .arg(&file)
        .env("PYTHONPATH", pythonpath)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let topics: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    let audio = &topics[id.stream(Stream::Audio)];
    assert_eq!(audio[0].as_u64(), Some(cell.audio.len() as u64), "{topics}");
    assert_eq!(audio[1], "pour.v1.AudioFrame");
    assert_eq!(audio[2]["sample_rate_hz"], 16000, "{audio}");
    let truth = &topics[id.stream(Stream::Truth)];
    assert_eq!(truth[0].as_u64(), Some(cell.truth.len() as u64));

    beats.abort();
    stop.store(true, Ordering::Relaxed);
    agent.join().unwrap().unwrap();

    // Replayed as site "replay": rebased to now, continuous, and the
    // inference service serves it like any live cell.
    let _svc = pour_inference::service::start(
        session.clone(),
        pour_inference::service::ServiceConfig {
            site: Some("replay".into()),
            model: concat!(env!("CARGO_MANIFEST_DIR"), "/../models/mpnet.onnx").into(),
            ..Default::default()
        },
    )
    .await
    .expect("the service starts (ORT_DYLIB_PATH set by make test)");
    let replayed = CellId::new("replay", "c1").unwrap();
    let (atx, arx) = std::sync::mpsc::channel();
    let _audio = session
        .declare_subscriber(replayed.stream(Stream::Audio))
        .callback(move |x| {
            let _ = atx.send((
                now_ns(),
                pour_zenoh::decode::<AudioFrame>("a", x.payload()).unwrap(),
            ));
        })
        .await
        .unwrap();
    // The fast replay's frames, by arrival time: its pace, without the
    // process start-up in it.
    let (ftx, frx) = std::sync::mpsc::channel();
    let _fast = session
        .declare_subscriber(CellId::new("fast", "c1").unwrap().stream(Stream::Audio))
        .callback(move |_| {
            let _ = ftx.send(now_ns());
        })
        .await
        .unwrap();
    let (etx, erx) = std::sync::mpsc::channel();
    let _est = session
        .declare_subscriber(replayed.stream(Stream::EstHeight))
        .callback(move |x| {
            let _ = etx.send(pour_zenoh::decode::<HeightEstimate>("e", x.payload()).unwrap());
        })
        .await
        .unwrap();
    let replay = |site: &str, speed: &str| {
        let t = Instant::now();
        let status = Command::new(env!("CARGO_BIN_EXE_pour-edge"))
            .args(["replay", "--site", site, "--speed", speed])
            .args(["--no-multicast-scouting", "--connect", &endpoint])
            .arg(&file)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .unwrap();
        assert!(status.success());
        t.elapsed()
    };
    let at_1x = replay("replay", "1");
    let audio: Vec<(i64, AudioFrame)> = arx.try_iter().collect();
    assert_eq!(audio.len(), cell.audio.len(), "every recorded frame, once");
    for w in audio.windows(2) {
        assert_eq!(w[1].1.sequence, w[0].1.sequence + 1);
        assert_eq!(w[1].1.first_sample_index, w[0].1.first_sample_index + 256);
    }
    for (arrived, a) in &audio {
        let age_ms = (arrived - a.first_sample_time_ns) / 1_000_000;
        assert!(
            (0..200).contains(&age_ms),
            "stamped as live: {age_ms} ms old on arrival"
        );
    }
    let estimates: Vec<HeightEstimate> = erx.try_iter().collect();
    println!(
        "replay: {} audio frames, {} estimates",
        audio.len(),
        estimates.len()
    );
    assert!(
        estimates.len() as f64 > 0.8 * audio.len() as f64,
        "{} estimates",
        estimates.len()
    );
    // As from a live cell: the first frames may wait for F/T (degraded).
    let degraded = estimates.iter().filter(|e| e.degraded).count();
    println!("replay: {degraded} degraded estimates");
    assert!(degraded * 20 <= estimates.len(), "{degraded} degraded");
    assert!(estimates.iter().all(|e| e.h_air_mm.is_finite()));

    // Four times faster: the same recording in a quarter of the time.
    let at_4x = replay("fast", "4");
    let spread_ms = |arrivals: &[i64]| {
        (arrivals.last().copied().unwrap_or(0) - arrivals.first().copied().unwrap_or(0)) / 1_000_000
    };
    let slow = spread_ms(&audio.iter().map(|a| a.0).collect::<Vec<_>>());
    let fast: Vec<i64> = frx.try_iter().collect();
    assert_eq!(fast.len(), audio.len(), "every frame at 4x too");
    let fast = spread_ms(&fast);
    println!(
        "replay took {at_1x:?} at 1x, {at_4x:?} at 4x; frames spread over {slow} ms and {fast} ms"
    );
    assert!(fast * 3 < slow, "{fast} ms at 4x vs {slow} ms at 1x");
}
