//! The microphone agent through cpal and ALSA, on the ALSA `null` device
//! (zero samples, delivered as fast as they are read: it has no clock, so
//! pacing cannot be checked here; the framer's timing is tested in
//! `mic::tests`): frames are published as contiguous 16 kHz hops stamped
//! from the capture start; a device that does not exist is reported by name
//! and retried, never a crash.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pour_edge::mic_agent::{self, MicConfig};
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::AudioFrame;

mod common;

#[tokio::test(flavor = "multi_thread")]
async fn captures_from_alsa_and_survives_a_missing_device() {
    let devices = mic_agent::list_devices().expect("ALSA answers");
    let null = devices
        .iter()
        .find(|d| d.starts_with("Discard all samples"))
        .unwrap_or_else(|| panic!("ALSA's null device among {devices:?}"));
    let (agent_session, client) = pour_zenoh::loopback_pair().await.unwrap();
    let cell = CellId::new("lab", "m1").unwrap();
    let (got, _sub) = common::collect::<AudioFrame>(&client, cell.stream(Stream::Audio)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    let run = |device: &str| {
        let cfg = MicConfig {
            cell: cell.clone(),
            device: Some(device.to_owned()),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let s = agent_session.clone();
        let stop2 = stop.clone();
        (
            stop,
            std::thread::spawn(move || mic_agent::run(&s, &cfg, &stop2)),
        )
    };
    let started = pour_zenoh::now_ns();
    let (stop, agent) = run("Discard all samples");
    tokio::time::sleep(Duration::from_millis(2500)).await;
    stop.store(true, Ordering::Relaxed);
    let report = agent.join().unwrap().unwrap();
    {
        let got = got.lock().unwrap();
        assert!(got.len() > 60, "{} frames from {null}", got.len());
        let first = &got[0];
        assert_eq!(first.first_sample_index, 0);
        let since_start_ms = (first.first_sample_time_ns - started) / 1_000_000;
        assert!(
            (-100..1000).contains(&since_start_ms),
            "{since_start_ms} ms"
        );
        assert!(
            got.windows(2)
                .all(|w| w[1].first_sample_index == w[0].first_sample_index + 256
                    && w[1].first_sample_time_ns - w[0].first_sample_time_ns == 16_000_000)
        );
        assert!(
            got.iter()
                .all(|f| f.sample_rate_hz == 16_000 && f.pcm_s16le.len() == 512)
        );
        assert!(
            got.iter().all(|f| f.pcm_s16le.iter().all(|&b| b == 0)),
            "silence"
        );
        assert!(report.stats.frames as usize >= got.len());
    }

    let (stop, agent) = run("no such microphone");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    stop.store(true, Ordering::Relaxed);
    let report = agent.join().unwrap().unwrap();
    assert!(report.reconnects >= 1, "{report:?}");
    assert_eq!(report.stats.frames, 0);
}
