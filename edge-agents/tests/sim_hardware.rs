//! End to end through emulated hardware: a simulated cell feeds a Net F/T
//! emulator (UDP) and a serial scale (a pseudo-terminal); the real Net F/T
//! and scale agents read them and publish on the cell's keys. What arrives
//! over Zenoh is what the simulator produced.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_edge::bridge::BridgeConfig;
use pour_edge::emulators::netft::NetFtEmulator;
use pour_edge::netft::Calibration;
use pour_edge::netft_agent::{self, NetFtConfig};
use pour_edge::scale::ScaleFormat;
use pour_edge::scale_agent::{self, ScaleConfig};
use pour_edge::sim_agent::{self, Hardware};
use pour_edge::simcell::{SimCell, SimCellConfig, container};
use pour_features::contract::FT_RATE_HZ;
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{GroundTruth, ScaleReading, WrenchBatch};
use pour_zenoh::now_ns;
use serialport::{SerialPort, TTYPort};

mod common;

/// The serial line, keeping a copy of what the simulated scale printed.
struct Tee(TTYPort, Arc<Mutex<String>>);

impl std::io::Write for Tee {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.1
            .lock()
            .unwrap()
            .push_str(&String::from_utf8_lossy(buf));
        self.0.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn real_agents_read_the_simulated_cell_through_emulators() {
    let emulator = NetFtEmulator::start(Calibration::default(), f64::from(FT_RATE_HZ))
        .await
        .unwrap();
    let (master, slave) = TTYPort::pair().unwrap();
    let (hub, client) = pour_zenoh::loopback_pair().await.unwrap();
    let cell = CellId::new("lab", "hw1").unwrap();

    let (ft, _ft_sub) = common::collect::<WrenchBatch>(&client, cell.stream(Stream::Ft)).await;
    let (scale, _scale_sub) =
        common::collect::<ScaleReading>(&client, cell.stream(Stream::Scale)).await;
    let (truth, _truth_sub) =
        common::collect::<GroundTruth>(&client, cell.stream(Stream::Truth)).await;

    // The simulated cell, its F/T and scale going to the emulators.
    let sim = SimCell::new(
        SimCellConfig {
            container: container("3").unwrap(),
            liquid: pour_sim::material::Liquid::WATER,
            noise: None,
            seed: 9,
            repeat_after_s: None,
            bridge: BridgeConfig::default(),
        },
        now_ns(),
    )
    .unwrap();
    let printed: Arc<Mutex<String>> = Arc::default();
    let hardware = Hardware {
        netft: Some(emulator.feed.clone()),
        scale: Some(Box::new(Tee(master, printed.clone()))),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let sim_thread = {
        let (stop, s, id) = (stop.clone(), hub.clone(), cell.clone());
        std::thread::spawn(move || {
            let pace = sim_agent::Pace::real_time(now_ns());
            sim_agent::run_with_hardware(&s, vec![(id, sim, hardware)], pace, &stop)
        })
    };
    // The real agents.
    let scale_cfg = ScaleConfig {
        cell: cell.clone(),
        device: slave.name().unwrap(),
        baud: 9600,
        format: ScaleFormat::default(),
        delay_ns: 0,
    };
    let scale_thread = {
        let (stop, s) = (stop.clone(), hub.clone());
        std::thread::spawn(move || scale_agent::run(&s, &scale_cfg, &stop))
    };
    let (ft_stop_tx, ft_stop_rx) = tokio::sync::oneshot::channel::<()>();
    let netft = tokio::spawn(netft_agent::run(
        hub.clone(),
        NetFtConfig {
            cell: cell.clone(),
            box_addr: emulator.rdt_addr,
            calibration: None,
            http_addr: emulator.http_addr.to_string(),
            rate_hz: f64::from(FT_RATE_HZ),
            bias: false,
        },
        async {
            let _ = ft_stop_rx.await;
        },
    ));
    tokio::time::sleep(Duration::from_millis(3500)).await;
    stop.store(true, Ordering::Relaxed);
    let _ = ft_stop_tx.send(());
    let ft_report = netft.await.unwrap().unwrap();
    let scale_report = scale_thread.join().unwrap().unwrap();
    sim_thread.join().unwrap().unwrap();
    drop(slave);

    let ft = ft.lock().unwrap();
    let scale = scale.lock().unwrap();
    let truth = truth.lock().unwrap();
    assert!(
        ft.len() > 120,
        "{} F/T batches in 3.5 s ({ft_report:?})",
        ft.len()
    );
    assert!(
        scale.len() >= 2,
        "{} scale readings ({scale_report:?})",
        scale.len()
    );
    assert_eq!(scale_report.bad_lines, 0);
    // The bottle hangs from the sensor: |F| is its weight, a few newtons.
    let w = ft.last().unwrap().samples[0].to_array();
    let f = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    assert!((2.0..30.0).contains(&f), "|F| = {f} N");
    // Every reading published is a line the simulated scale printed.
    let printed = printed.lock().unwrap();
    let lines: Vec<&str> = printed.lines().collect();
    for (r, line) in scale.iter().zip(&lines) {
        let mass: f64 = line
            .trim_start_matches("ST,GS,+")
            .trim_start_matches("US,GS,+")
            .trim_end_matches(" g")
            .trim()
            .parse()
            .unwrap();
        assert_eq!(r.mass_g, mass, "{line}");
        assert_eq!(r.stable, line.starts_with("ST"));
    }
    assert!(!truth.is_empty());
}
