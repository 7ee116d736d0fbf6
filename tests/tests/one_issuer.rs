//! One controller per cell (issue 26, point 9), as processes behind this
//! test's router: two workers of one id and an unsharded service, all
//! started at once beside a simulated site of two cells that the autopilot
//! keeps pouring. One of the three serves; the other two exit, saying why;
//! and over the whole run (`POUR_ONE_ISSUER_S`, 60 s by default) every
//! command on every cell's `cmd` comes from that one process.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_demo::autopilot::FinishedPour;
use pour_e2e::{Child, CommandKeys};
use pour_proto::v1::PourCommand;
use pour_zenoh::decode;

const CELLS: [&str; 2] = ["c1", "c2"];

fn run_for() -> Duration {
    let s = std::env::var("POUR_ONE_ISSUER_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    Duration::from_secs(s)
}

/// The process an issuer names: `pour-inference/{id}-{instance}`, without
/// the worker thread and the pour slot after it.
fn process_of(issuer: &str) -> String {
    issuer
        .rsplit_once("/w")
        .map_or(issuer, |(p, _)| p)
        .to_owned()
}

#[tokio::test(flavor = "multi_thread")]
async fn of_three_controllers_started_at_once_only_one_ever_commands_a_cell() {
    let (router, endpoint) = pour_e2e::router_here().await;
    let client = pour_e2e::client_of(&endpoint);
    let keys = CommandKeys::new("lab", &CELLS);
    let commands: Arc<Mutex<Vec<(String, String)>>> = Arc::default();
    let c = commands.clone();
    let _cmd = router
        .declare_subscriber("pour/v1/lab/*/cmd")
        .callback(move |s| {
            if let Ok(cmd) = decode::<PourCommand>("cmd", s.payload()) {
                let cell = s.key_expr().as_str().to_owned();
                c.lock().unwrap().push((cell, process_of(&cmd.issuer)));
            }
        })
        .await
        .unwrap();
    let _sim = pour_e2e::spawn_sim(&endpoint, &keys, &CELLS, "1,2");
    let site = ["--site", "lab"];
    let mut controllers: Vec<Child> = [
        &["--worker-id", "w-1"][..],
        &["--worker-id", "w-1"],
        &["--unsharded"],
    ]
    .iter()
    .map(|extra| {
        let args = [&client[..], &site, extra, &keys.args()].concat();
        Child::spawn("pour-inference", &args)
    })
    .collect();
    let (tx, mut ended) = tokio::sync::mpsc::unbounded_channel::<FinishedPour>();
    let pilot = pour_e2e::brisk_pilot(&router, tx).await;
    let started = Instant::now();
    tokio::time::sleep(run_for()).await;
    drop(pilot);
    let mut pours = 0;
    while ended.try_recv().is_ok() {
        pours += 1;
    }
    let exited: Vec<bool> = controllers
        .iter_mut()
        .map(|c| c.0.try_wait().ok().flatten().is_some_and(|s| !s.success()))
        .collect();
    let commands = commands.lock().unwrap();
    let issuers: BTreeSet<&String> = commands.iter().map(|(_, p)| p).collect();
    println!(
        "{:?}: {} commands, {pours} pours ended, issuers {issuers:?}, exited {exited:?}",
        started.elapsed(),
        commands.len()
    );
    assert_eq!(exited.iter().filter(|e| **e).count(), 2, "two gave way");
    assert_eq!(issuers.len(), 1, "one issuer over every cell");
    for cell in CELLS {
        let key = format!("pour/v1/lab/{cell}/cmd");
        assert!(
            commands.iter().any(|(k, _)| *k == key),
            "{cell} was commanded"
        );
    }
    assert!(pours >= 2, "{pours} pours ended");
}
