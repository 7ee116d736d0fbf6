//! Three inference workers share a site's cells through a Zenoh router (this
//! test's session, in router mode); one is killed (SIGKILL) while a cell it
//! serves is pouring. Its cells move to the other two within a second, no
//! cell is ever served by two workers, the pour it left is recorded as
//! aborted by the new owner, and every pour record survives.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_demo::autopilot::{AutopilotConfig, FinishedPour};
use pour_e2e::{Child, wait_for};
use pour_proto::keys::{self, Key, Stream};
use pour_proto::v1::{PourState, PourStatus};
use pour_zenoh::ZenohArgs;
use pour_zenoh::decode;
use pour_zenoh::zenoh::query::{ConsolidationMode, QueryTarget};

const WORKERS: [&str; 3] = ["w-a", "w-b", "w-c"];
const CELLS: [&str; 4] = ["c1", "c2", "c3", "c4"];

/// Arrivals per cell: estimates (instants) and statuses (instant, status).
#[derive(Default)]
struct Heard {
    estimates: HashMap<String, Vec<Instant>>,
    statuses: HashMap<String, Vec<(Instant, PourStatus)>>,
}

fn cell_name(key: &str) -> Option<String> {
    match keys::parse(key) {
        Ok(Key::Stream { cell, .. }) => Some(cell.cell().to_owned()),
        _ => None,
    }
}

/// The longest silence between `from` and `to` in a list of arrivals.
fn longest_gap(times: &[Instant], from: Instant, to: Instant) -> Duration {
    let mut last = from;
    let mut gap = Duration::ZERO;
    for &t in times.iter().filter(|t| **t > from && **t < to) {
        gap = gap.max(t - last);
        last = t;
    }
    gap.max(to.saturating_duration_since(last))
}

#[tokio::test(flavor = "multi_thread")]
async fn killing_a_worker_moves_its_cells_within_a_second_and_loses_no_pour() {
    let endpoint = pour_zenoh::free_loopback_endpoint().unwrap();
    let router = pour_zenoh::open(&ZenohArgs {
        mode: Some("router".into()),
        listen: vec![endpoint.clone()],
        no_multicast_scouting: true,
        ..ZenohArgs::default()
    })
    .await
    .unwrap();
    let client = [
        "--mode",
        "client",
        "--no-multicast-scouting",
        "--connect",
        &endpoint,
    ];
    let mut workers: BTreeMap<&str, Child> = WORKERS
        .iter()
        .map(|w| {
            let args = [&client[..], &["--site", "lab", "--worker-id", w]].concat();
            (*w, Child::spawn("pour-inference", &args))
        })
        .collect();
    let heard = Arc::new(Mutex::new(Heard::default()));
    let h = heard.clone();
    let _est = router
        .declare_subscriber(keys::stream_of_all_cells(Some("lab"), Stream::EstHeight).unwrap())
        .callback(move |s| {
            if let (Some(c), Ok(mut h)) = (cell_name(s.key_expr().as_str()), h.lock()) {
                h.estimates.entry(c).or_default().push(Instant::now());
            }
        })
        .await
        .unwrap();
    let h = heard.clone();
    let _status = router
        .declare_subscriber(keys::stream_of_all_cells(Some("lab"), Stream::Status).unwrap())
        .callback(move |s| {
            let key = s.key_expr().as_str();
            if let (Some(c), Ok(st), Ok(mut h)) = (
                cell_name(key),
                decode::<PourStatus>(key, s.payload()),
                h.lock(),
            ) {
                h.statuses.entry(c).or_default().push((Instant::now(), st));
            }
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let _sim = Child::spawn(
        "pour-edge",
        &[
            &["sim"][..],
            &client,
            &["--site", "lab", "--cells", &CELLS.join(",")],
            &["--containers", "1,2,4,5", "--repeat-after", "1"],
        ]
        .concat(),
    );
    let (tx, mut ended) = tokio::sync::mpsc::unbounded_channel::<FinishedPour>();
    let pilot = pour_demo::pilot::start(
        router.clone(),
        "lab",
        AutopilotConfig {
            rest_ns: 300_000_000,
        },
        tx,
    )
    .await
    .unwrap();
    let mut finished: Vec<FinishedPour> = Vec::new();

    // Every cell is served; then find a worker carrying a pour well under way.
    let serving = |h: &Heard, cell: &str| {
        h.statuses
            .get(cell)
            .and_then(|v| v.last())
            .map(|(_, s)| s.clone())
    };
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
}

fn check_service_continuity(
    h: &Heard,
    killed: Instant,
    victim_worker: &str,
    owned_before: &[String],
) {
    // No cell unserved for more than a second: estimates keep coming.
    for c in CELLS {
        let times = h.estimates.get(c).map(Vec::as_slice).unwrap_or(&[]);
        let gap = longest_gap(
            times,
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
    assert!(
        aborted.reason.contains(victim_worker),
        "{}",
        aborted.reason
    );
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
