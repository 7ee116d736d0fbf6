//! The Net F/T agent against the emulated box over loopback: calibration
//! read from the box's XML, simulated wrenches published in 8-sample
//! batches with the right values, lost records and garbage counted. And an
//! independent client, the PyPI `netft` package, reads correct counts from
//! the emulator: the emulator speaks the real protocol.

use std::collections::HashSet;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_edge::emulators::netft::NetFtEmulator;
use pour_edge::netft::Calibration;
use pour_edge::netft_agent::{self, NetFtConfig, fetch_calibration};
use pour_features::contract::FT_RATE_HZ;
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::WrenchBatch;
use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::container::Container;

mod common;

fn calibration() -> Calibration {
    Calibration {
        counts_per_force: 1_000_000.0,
        counts_per_torque: 2_000_000.0,
    }
}

/// Two seconds of a simulated cell's F/T samples.
fn simulated_wrenches() -> Vec<[f32; 6]> {
    let mut cell = Cell::new(Scenario::new(Container::builtin(2).unwrap(), 4)).unwrap();
    let mut out = StepOutput::default();
    let mut all = Vec::new();
    while all.len() < 1000 {
        cell.step(0.016, &mut out);
        all.extend_from_slice(&out.ft);
    }
    all
}

#[tokio::test(flavor = "multi_thread")]
async fn the_agent_publishes_what_the_box_streams() {
    let emulator = NetFtEmulator::start(calibration(), f64::from(FT_RATE_HZ))
        .await
        .unwrap();
    let fed = simulated_wrenches();
    emulator.feed(fed.iter().copied());
    if let Ok(mut f) = emulator.feed.lock() {
        f.lose = HashSet::from([200, 201, 202]);
        f.garbage = true;
    }
    let http = emulator.http_addr.to_string();
    let cal = fetch_calibration(&http).await.unwrap();
    assert_eq!(cal, calibration());

    let (agent_session, client) = pour_zenoh::loopback_pair().await.unwrap();
    let cell = CellId::new("lab", "ft1").unwrap();
    let status: Arc<Mutex<Vec<serde_json::Value>>> = Arc::default();
    let s2 = status.clone();
    let _status_sub = client
        .declare_subscriber(cell.agent_status("netft").unwrap())
        .callback(move |s| {
            s2.lock()
                .unwrap()
                .push(serde_json::from_slice(&s.payload().to_bytes()).unwrap())
        })
        .await
        .unwrap();
    let (got, _sub) = common::collect::<WrenchBatch>(&client, cell.stream(Stream::Ft)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let cfg = NetFtConfig {
        cell: cell.clone(),
        box_addr: emulator.rdt_addr,
        calibration: None,
        http_addr: http,
        rate_hz: f64::from(FT_RATE_HZ),
        bias: false,
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let agent = tokio::spawn(netft_agent::run(agent_session, cfg, async {
        let _ = stop_rx.await;
    }));
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let _ = stop_tx.send(());
    let report = agent.await.unwrap().unwrap();

    assert_eq!(report.rdt.malformed, 1, "{report:?}");
    assert_eq!(report.rdt.lost, 3, "{report:?}");
    // The counters are published for the rest of the system too.
    let status = status.lock().unwrap();
    let last = status.last().expect("an agent status");
    assert_eq!(last["agent"], "netft");
    assert_eq!(last["state"], "running");
    assert_eq!(last["counters"]["rdt"]["malformed"], 1, "{last}");
    let got = got.lock().unwrap();
    assert!(got.len() > 60, "{} batches in 1.5 s", got.len());
    let sent = emulator.feed.lock().unwrap().sent.clone();
    // Every published sample equals the fed wrench at its rdt index, to the
    // count resolution.
    let first_seq = sent[0].0;
    let mut checked = 0;
    for b in got.iter() {
        assert!(b.samples.len() <= 8 && (b.sample_rate_hz - 500.0).abs() < 1e-3);
        for (k, w) in b.samples.iter().enumerate() {
            let seq = first_seq as u64 + b.first_sample_index + k as u64;
            let fed_w = fed[(seq - 1) as usize];
            let got_w = w.to_array();
            for c in 0..6 {
                assert!(
                    (got_w[c] - fed_w[c]).abs() < 2e-6,
                    "sample {seq} channel {c}: {} vs {}",
                    got_w[c],
                    fed_w[c]
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 500);
    let gap = got
        .iter()
        .find(|b| b.lost_samples > 0)
        .expect("a batch after the gap");
    assert_eq!(gap.lost_samples, 3);
    assert_eq!(gap.first_sample_index, (203 - first_seq) as u64);
}

#[tokio::test(flavor = "multi_thread")]
async fn the_pypi_netft_client_reads_the_emulator() {
    let emulator = NetFtEmulator::start(calibration(), f64::from(FT_RATE_HZ))
        .await
        .unwrap();
    emulator.feed([[1.5, -2.0, 9.81, 0.1, 0.2, -0.3]]);
    let pythonpath = match std::env::var("POUR_PYTHONPATH") {
        Ok(p) => p,
        Err(_) => {
            let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/setup-python.sh");
            let out = Command::new(script)
                .output()
                .expect("running setup-python.sh");
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            String::from_utf8(out.stdout).unwrap().trim().to_owned()
        }
    };
    // NetFT's Sensor always addresses port 49152; point its socket at ours.
    let program = format!(
        "from NetFT import Sensor\n\
         s = Sensor('127.0.0.1')\n\
         s.sock.settimeout(3)\n\
         s.sock.connect(('127.0.0.1', {port}))\n\
         print(s.getMeasurement())\n\
         print(s.getMeasurement())\n",
        port = emulator.rdt_addr.port()
    );
    let out = tokio::task::spawn_blocking(move || {
        Command::new("python3")
            .args(["-c", &program])
            .env("PYTHONPATH", pythonpath)
            .output()
    })
    .await
    .unwrap()
    .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let expected = "[1500000, -2000000, 9810000, 200000, 400000, -600000]";
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines, vec![expected, expected], "{stdout}");
}
