//! The scale agent against a pseudo-terminal emulator: readings published
//! with their values and flags, garbage and partial lines survived, a
//! vanished device reported and retried.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pour_edge::scale::ScaleFormat;
use pour_edge::scale_agent::{self, ScaleConfig};
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::ScaleReading;
use serialport::{SerialPort, TTYPort};

mod common;

#[tokio::test(flavor = "multi_thread")]
async fn readings_garbage_and_unplugging() {
    let (mut master, slave) = TTYPort::pair().expect("a pseudo-terminal pair");
    let device = slave.name().expect("the pty has a name");
    let (agent_session, client) = pour_zenoh::loopback_pair().await.unwrap();
    let cell = CellId::new("lab", "s1").unwrap();
    let (got, _sub) = common::collect::<ScaleReading>(&client, cell.stream(Stream::Scale)).await;
    let cfg = ScaleConfig {
        cell: cell.clone(),
        device: device.clone(),
        baud: 9600,
        format: ScaleFormat::default(),
        delay_ns: 50_000_000,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let agent = {
        let (stop, s) = (stop.clone(), agent_session.clone());
        std::thread::spawn(move || scale_agent::run(&s, &cfg, &stop))
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = pour_zenoh::now_ns();
    for chunk in [
        &b"ST,GS,+  123.4 g\r\n"[..],
        b"\x00\xff\xfe##garbage\r\n",
        b"US,GS,+  1",
        b"30.0 g\r\n",
        b"OL,GS,+ ----- g\r\n",
        b"ST,NT,-    2.5 g\r\n",
    ] {
        master.write_all(chunk).unwrap();
        master.flush().unwrap();
        tokio::time::sleep(Duration::from_millis(60)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Unplugged: the device vanishes; the agent keeps running and retrying.
    drop(master);
    drop(slave);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    stop.store(true, Ordering::Relaxed);
    let report = agent.join().unwrap().unwrap();

    let got = got.lock().unwrap();
    let values: Vec<(f64, bool, bool)> = got.iter().map(|r| (r.mass_g, r.stable, r.net)).collect();
    assert_eq!(
        values,
        vec![
            (123.4, true, false),
            (130.0, false, false),
            (-2.5, true, true)
        ]
    );
    assert!(got.windows(2).all(|w| w[1].sequence == w[0].sequence + 1));
    assert!(got[0].time_ns < pour_zenoh::now_ns() && got[0].time_ns > before - 60_000_000);
    assert_eq!(report.readings, 3);
    assert_eq!(report.bad_lines, 2, "{report:?}");
    assert!(report.disconnects >= 1, "{report:?}");
    assert!(report.open_failures >= 1, "{report:?}");
}
