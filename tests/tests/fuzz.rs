//! Mutated payloads (issue 26, point 13): 10^5 per key, from valid messages
//! of a simulated pour, into the engine (its decoders, aligner, resonance
//! tracker, model and controller), the robot bridge (open and keyed) and the
//! gateway's view, and through every `pour.v1` decoder. No panic; resident
//! memory grows by under 10 MB; the cell being fuzzed still answers a target
//! within 100 ms. `POUR_FUZZ_N` sets the count per key (`make fuzz`: 10^6).

use std::time::Instant;

use pour_e2e::fuzz::{Mutator, rss_kib};
use pour_e2e::inproc::{Bench, MS};
use pour_edge::bridge::{Bridge, BridgeConfig, CommandAuth};
use pour_inference::engine::Inbound;
use pour_proto::Message;
use pour_proto::auth::CommandKey;
use pour_proto::keys::CellId;
use pour_proto::v1::*;
use pour_sim::wire::WireMessage;
use pour_web::view::{Update, View};

fn count() -> usize {
    std::env::var("POUR_FUZZ_N")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(100_000)
}

/// A stream's name, its corpus, and how its bytes reach the engine.
type Key<'a> = (&'a str, &'a Vec<Vec<u8>>, fn(Vec<u8>) -> Inbound);

/// Valid payloads of a pour: sensors, commands, statuses.
#[derive(Default)]
struct Corpus {
    audio: Vec<Vec<u8>>,
    ft: Vec<Vec<u8>>,
    scale: Vec<Vec<u8>>,
    cmd: Vec<Vec<u8>>,
    status: Vec<Vec<u8>>,
    robot: Vec<Vec<u8>>,
}

fn corpus(bench: &mut Bench) -> Corpus {
    let mut c = Corpus::default();
    let start = bench.t + 1_000 * MS;
    while bench.t < start + 4_000 * MS {
        let (mut audio, mut ft, mut scale, mut cmd) = (vec![], vec![], vec![], vec![]);
        bench.step(
            |m| {
                match m {
                    WireMessage::Audio(a) => audio.push(a.encode_to_vec()),
                    WireMessage::Ft(f) => ft.push(f.encode_to_vec()),
                    WireMessage::Scale(s) => scale.push(s.encode_to_vec()),
                    WireMessage::Truth(_) => {}
                }
                true
            },
            |_, command| {
                cmd.push(command.encode_to_vec());
                true
            },
        );
        c.audio.extend(audio);
        c.ft.extend(ft);
        c.scale.extend(scale);
        c.cmd.extend(cmd);
        if let Some(s) = &bench.status {
            c.status.push(s.encode_to_vec());
        }
        if let Some(r) = bench.sim.bridge.report(bench.t, true) {
            c.robot.push(r.encode_to_vec());
        }
        if bench.t == start {
            bench.start(60.0);
        }
    }
    c
}

/// Every decoder of the contract over mutations of `corpus`.
fn decoders(corpus: &[Vec<u8>], n: usize, seed: u64) {
    let mut m = Mutator::new(corpus, seed);
    for _ in 0..n / 10 {
        let b = m.payload();
        let _ = AudioFrame::decode(b.as_slice());
        let _ = WrenchBatch::decode(b.as_slice());
        let _ = ScaleReading::decode(b.as_slice());
        let _ = HeightEstimate::decode(b.as_slice());
        let _ = PourStatus::decode(b.as_slice());
        let _ = ContainerProfile::decode(b.as_slice());
        let _ = PourCommand::decode(b.as_slice());
        let _ = RobotState::decode(b.as_slice());
        let _ = TargetRequest::decode(b.as_slice());
        let _ = ContainerSpec::decode(b.as_slice());
        let _ = CellInfo::decode(b.as_slice());
        let _ = PourRecord::decode(b.as_slice());
        let _ = GroundTruth::decode(b.as_slice());
    }
}

#[test]
fn mutated_payloads_never_panic_leak_or_stall_a_cell() {
    let n = count();
    let mut bench = Bench::new(2, 17);
    let c = corpus(&mut bench);
    let cell = bench.id.clone();
    // Half the payloads go to cells the engine has not seen, so that the
    // mutations reach fresh streams (the real cell's indices are past).
    let ghosts: Vec<CellId> = (0..200)
        .map(|i| CellId::new("lab", &format!("ghost-{i}")).unwrap())
        .collect();
    let rss_before = rss_kib();
    let started = Instant::now();
    let mut out = Vec::new();
    let mut t = bench.t;
    let keys: [Key; 4] = [
        ("audio", &c.audio, Inbound::Audio),
        ("ft", &c.ft, Inbound::Ft),
        ("scale", &c.scale, Inbound::Scale),
        ("robot", &c.robot, Inbound::Robot),
    ];
    for (k, (name, corpus, inbound)) in keys.into_iter().enumerate() {
        let mut m = Mutator::new(corpus, 1 + k as u64);
        for i in 0..n {
            t += 50_000;
            let id = if i % 10 == 0 {
                &ghosts[i % ghosts.len()]
            } else {
                &cell
            };
            bench.engine.handle(id, inbound(m.payload()), t, &mut out);
            if i % 64 == 0 {
                bench.engine.run_due(t, &mut out).expect("the model runs");
                bench.engine.tick(t, &mut out);
                out.clear();
            }
        }
        println!(
            "engine, {name}: {n} mutated payloads, RSS {} KiB",
            rss_kib()
        );
    }

    // The bridge, open and keyed.
    let key = CommandKey::generate().unwrap();
    for auth in [
        CommandAuth::Open,
        CommandAuth::Key {
            cell: cell.clone(),
            key,
        },
    ] {
        let mut bridge = Bridge::new(BridgeConfig {
            auth,
            ..BridgeConfig::default()
        });
        let mut m = Mutator::new(&c.cmd, 7);
        for i in 0..n {
            if let Ok(cmd) = PourCommand::decode(m.payload().as_slice()) {
                bridge.on_command(&cmd, t + i as i64 * 1_000);
            }
            bridge.tick(t + i as i64 * 1_000);
        }
    }

    // The gateway's view.
    let mut view = View::default();
    let mut m = Mutator::new(&c.status, 9);
    for i in 0..n {
        let id = if i % 10 == 0 {
            &ghosts[i % ghosts.len()]
        } else {
            &cell
        };
        let b = m.payload();
        if let Ok(s) = PourStatus::decode(b.as_slice()) {
            view.apply(id, Update::Status(s), t);
        }
        if let Ok(e) = HeightEstimate::decode(b.as_slice()) {
            view.apply(id, Update::Estimate(e), t);
        }
        if i % 1000 == 0 {
            let _ = view.list(t);
            let _ = view.detail(id, t);
        }
    }

    let all: Vec<Vec<u8>> = [&c.audio, &c.ft, &c.scale, &c.cmd, &c.status, &c.robot]
        .into_iter()
        .flatten()
        .cloned()
        .collect();
    decoders(&all, n, 11);

    let grew_kib = rss_kib().saturating_sub(rss_before);
    println!(
        "fuzzed {n} payloads per key in {:.1} s; RSS grew {grew_kib} KiB",
        started.elapsed().as_secs_f64()
    );
    assert!(grew_kib < 10 * 1024, "RSS grew {grew_kib} KiB");

    // The fuzzed cell still answers a target at once.
    let asked = Instant::now();
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    let req = TargetRequest::start_at_h_air_mm(50.0);
    bench
        .engine
        .handle(&cell, Inbound::Target(req, tx), t, &mut out);
    let reply = rx.try_recv().expect("answered at once");
    let took = asked.elapsed();
    println!("target answered in {took:?}: {reply:?}");
    assert!(took.as_millis() < 100, "{took:?}");
}
