//! Three inference workers share a site's cells through a Zenoh router (this
//! test's session, in router mode); one is killed (SIGKILL) while a cell it
//! serves is pouring. Its cells move to the other two within a second, no
//! cell is ever served by two workers, the pour it left is recorded as
//! aborted by the new owner, and every pour record survives. Two gateways
//! side by side show the same cells and the same history.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use pour_demo::autopilot::FinishedPour;
use pour_e2e::{Child, Heard, SiteWatch, wait_for};
use pour_proto::keys;
use pour_proto::v1::PourState;
use pour_zenoh::zenoh::query::{ConsolidationMode, QueryTarget};

const WORKERS: [&str; 3] = ["w-a", "w-b", "w-c"];
const CELLS: [&str; 4] = ["c1", "c2", "c3", "c4"];

#[tokio::test(flavor = "multi_thread")]
async fn killing_a_worker_moves_its_cells_within_a_second_and_loses_no_pour() {
    let (router, endpoint) = pour_e2e::router_here().await;
    let client = pour_e2e::client_of(&endpoint);
    let keys = pour_e2e::CommandKeys::new("lab", &CELLS);
    let mut workers: BTreeMap<&str, Child> = WORKERS
        .iter()
        .map(|w| {
            let args = [
                &client[..],
                &["--site", "lab", "--worker-id", w],
                &keys.args(),
            ]
            .concat();
            (*w, Child::spawn("pour-inference", &args))
        })
        .collect();
    let gateways: Vec<(String, Child)> = (0..2)
        .map(|_| {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .unwrap()
                .port();
            let http = format!("127.0.0.1:{port}");
            let args = [&client[..], &["--site", "lab", "--http", &http]].concat();
            let child = Child::spawn("pour-web", &args);
            (http, child)
        })
        .collect();
    let watch = SiteWatch::start(&router, "lab").await.unwrap();
    let heard = watch.heard.clone();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let _sim = pour_e2e::spawn_sim(&endpoint, &keys, &CELLS, "1,2,4,5");
    let (tx, mut ended) = tokio::sync::mpsc::unbounded_channel::<FinishedPour>();
    let pilot = pour_e2e::brisk_pilot(&router, tx).await;
    let mut finished: Vec<FinishedPour> = Vec::new();

    // Every cell is served; then find a worker carrying a pour well under way.
    let serving = |h: &Heard, cell: &str| h.last_status(cell);
    let victim = wait_for(Duration::from_secs(90), || {
        while let Ok(p) = ended.try_recv() {
            finished.push(p);
        }
        let h = heard.lock().ok()?;
        CELLS.iter().find_map(|c| {
            let s = serving(&h, c)?;
            let pouring = s.state == PourState::Pouring as i32
                && s.time_ns - s.pour_started_ns > 1_500_000_000;
            (pouring && finished.len() >= 2).then(|| (c.to_string(), s.worker.clone(), s.pour_id))
        })
    })
    .await
    .expect("a cell pours after two pours ended");
    let (victim_cell, victim_worker, victim_pour) = victim;
    let owned_before: Vec<String> = {
        let h = heard.lock().unwrap();
        CELLS
            .iter()
            .filter(|c| serving(&h, c).is_some_and(|s| s.worker == victim_worker))
            .map(|c| c.to_string())
            .collect()
    };
    workers
        .get_mut(victim_worker.as_str())
        .expect("the status names a worker of this test")
        .kill();
    let killed = Instant::now();
    println!(
        "killed {victim_worker} (cells {owned_before:?}) pouring {victim_cell} #{victim_pour}"
    );

    tokio::time::sleep(Duration::from_secs(6)).await;
    while let Ok(p) = ended.try_recv() {
        finished.push(p);
    }
    drop(pilot);
    check_service_continuity(
        &heard.lock().unwrap(),
        killed,
        &victim_worker,
        &owned_before,
    );

    // The pour in the air is recorded as aborted, and every pour that ended
    // is in the history the survivors give.
    check_records(
        &router,
        &finished,
        &victim_cell,
        &victim_worker,
        victim_pour,
    )
    .await;
    check_gateways_agree(&gateways);
}

fn get_json(http: &str, path: &str) -> serde_json::Value {
    let out = std::process::Command::new("curl")
        .args(["-sf", &format!("http://{http}{path}")])
        .output()
        .expect("curl runs");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{http}{path}: {e}"))
}

/// Stateless gateways: the same cells in the same states and containers, and
/// the same pour history, from either.
fn check_gateways_agree(gateways: &[(String, Child)]) {
    let facts = |http: &str| {
        let cells = get_json(http, "/api/cells");
        let mut out: Vec<(String, String, String)> = cells
            .as_array()
            .unwrap()
            .iter()
            .map(|c| {
                let text = |k: &str| c[k].as_str().unwrap_or("").to_owned();
                (text("cell"), text("state"), text("container_id"))
            })
            .collect();
        out.sort();
        let history: Vec<_> = CELLS
            .iter()
            .map(|c| get_json(http, &format!("/api/cells/{c}/pours")))
            .map(|rows| {
                let mut r: Vec<(u64, String)> = rows
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|r| (r["pour_id"].as_u64().unwrap(), r["outcome"].to_string()))
                    .collect();
                r.sort();
                r
            })
            .collect();
        (out, history)
    };
    // A pour may change state between the two requests: ask again then.
    let mut last = None;
    for _ in 0..5 {
        let (a, b) = (facts(&gateways[0].0), facts(&gateways[1].0));
        assert_eq!(a.0.len(), CELLS.len(), "{a:?}");
        if a == b {
            println!("gateways agree: {:?}", a.0);
            return;
        }
        last = Some((a, b));
        std::thread::sleep(std::time::Duration::from_millis(150));
    }
    panic!("two gateways disagree: {last:?}");
}

fn check_service_continuity(
    h: &Heard,
    killed: Instant,
    victim_worker: &str,
    owned_before: &[String],
) {
    // No cell unserved for more than a second: estimates keep coming.
    for c in CELLS {
        let gap = h.longest_gap(
            c,
            killed - Duration::from_secs(2),
            killed + Duration::from_secs(6),
        );
        println!(
            "{c}: longest gap in estimates around the kill {} ms",
            gap.as_millis()
        );
        assert!(gap < Duration::from_secs(1), "{c} unserved for {gap:?}");
    }
    // The moved cells' statuses now come from a survivor, within a second.
    for c in owned_before {
        let after = h.statuses[c.as_str()]
            .iter()
            .find(|(t, s)| *t > killed && s.worker != victim_worker)
            .map(|(t, s)| (*t - killed, s.worker.clone()))
            .expect("a survivor serves the cell");
        println!(
            "{c}: served by {} {} ms after the kill",
            after.1,
            after.0.as_millis()
        );
        assert!(after.0 < Duration::from_secs(1), "{c}: {after:?}");
    }
    // Never two workers at once: each cell's statuses change worker at most
    // once, and only the killed worker's cells change at all.
    for c in CELLS {
        let mut runs: Vec<&str> = Vec::new();
        for (_, s) in &h.statuses[c] {
            if runs.last() != Some(&s.worker.as_str()) {
                runs.push(&s.worker);
            }
        }
        let expected = if owned_before.iter().any(|o| o == c) {
            2
        } else {
            1
        };
        assert_eq!(runs.len(), expected, "{c} served by {runs:?}");
        // Two workers serving one cell would double its estimate rate (62.5/s).
        let times = &h.estimates[c];
        let most = (0..12)
            .map(|i| killed - Duration::from_secs(3) + Duration::from_millis(500 * i))
            .map(|from| {
                times
                    .iter()
                    .filter(|t| **t >= from && **t < from + Duration::from_secs(1))
                    .count()
            })
            .max()
            .unwrap_or(0);
        assert!(most < 90, "{c}: {most} estimates in one second");
    }
}

async fn check_records(
    router: &pour_zenoh::zenoh::Session,
    finished: &[FinishedPour],
    victim_cell: &str,
    victim_worker: &str,
    victim_pour: u64,
) {
    let aborted = finished
        .iter()
        .find(|p| p.cell.cell() == victim_cell && p.pour_id == victim_pour)
        .expect("the killed worker's pour is reported ended");
    assert_eq!(aborted.outcome, PourState::Aborted, "{aborted}");
    assert!(aborted.reason.contains(victim_worker), "{}", aborted.reason);
    let replies = router
        .get(format!(
            "{}?limit=1000",
            keys::service_pours("lab").unwrap()
        ))
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let mut logged = std::collections::HashSet::new();
    let mut answers = 0;
    while let Ok(r) = replies.recv_async().await {
        let Ok(sample) = r.result() else { continue };
        answers += 1;
        let rows: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        for row in rows.as_array().unwrap() {
            logged.insert((
                row["cell"].as_str().unwrap().to_owned(),
                row["pour_id"].as_u64().unwrap(),
                row["outcome"].as_str().unwrap().to_owned(),
            ));
        }
    }
    assert_eq!(answers, 2, "the two survivors answer");
    println!(
        "{} pours ended, {} in the logs",
        finished.len(),
        logged.len()
    );
    for p in finished {
        let outcome = format!("{:?}", p.outcome).to_lowercase();
        assert!(
            logged.contains(&(p.cell.to_string(), p.pour_id, outcome)),
            "{p} is not in the pour logs: {logged:?}"
        );
    }
}
