//! A site on separate machines, as network namespaces made by this test:
//! the site machine (the Zenoh router with deploy/zenoh/site-router.json5 and the
//! inference worker), two cells (a simulated cell agent each, as Zenoh
//! clients of the router) and the gateway, each with its own address on a
//! veth link to the site; this test joins as an operator on a link of its
//! own. One cell's link is cut mid-pour: its robot stops through the
//! bridge's deadman, the other cell goes on unaffected, and the cell rejoins
//! when the link returns. And a worker's machine cut off: its cells move to
//! the other worker soon after the lease of deploy/zenoh/worker.json5. Needs
//! root and iproute2; the router is `pour-router`, the workspace's zenoh in
//! router mode.

use std::process::Command;
use std::time::{Duration, Instant};

use pour_e2e::netns::{Lab, client_of, operator_session};
use pour_e2e::{Child, SiteWatch, Watch, binary, wait_for};
use pour_proto::keys::CellId;
use pour_proto::v1::PourState;

/// The gateway's cell list, fetched inside its namespace.
fn gateway_cells(ns: &str) -> Option<serde_json::Value> {
    let out = Command::new("ip")
        .args([
            "netns",
            "exec",
            ns,
            "curl",
            "-sf",
            "http://127.0.0.1:8080/api/cells",
        ])
        .output()
        .ok()?;
    serde_json::from_slice(&out.stdout).ok()
}

/// Whether the gateway shows `cell` as heard from recently.
fn gateway_live(ns: &str, cell: &str) -> Option<bool> {
    let cells = gateway_cells(ns)?;
    let c = cells.as_array()?.iter().find(|c| c["cell"] == cell)?;
    c["health"]["stale"].as_bool().map(|stale| !stale)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_cut_cell_link_stops_its_robot_leaves_the_others_alone_and_rejoins() {
    let mut lab = Lab::new(&format!("pn{}", std::process::id() % 100_000), 213)
        .expect("making network namespaces (this test needs root and iproute2)");
    let c1 = lab.attach(Some("c1")).unwrap();
    let c2 = lab.attach(Some("c2")).unwrap();
    let gw = lab.attach(Some("gw")).unwrap();
    let operator = lab.attach(None).unwrap();
    let hub = Some(lab.hub.as_str());

    let _router = lab.start_router(&operator).await;
    let spawn = |name: &str, ns: Option<&str>, zenoh: &[String], rest: &[&str]| {
        let args: Vec<&str> = zenoh
            .iter()
            .map(String::as_str)
            .chain(rest.iter().copied())
            .collect();
        Child::spawn_program(&binary(name), &args, ns)
    };
    let site_client = client_of("127.0.0.1");
    let keys = pour_e2e::CommandKeys::new("lab", &["c1", "c2"]);
    let worker_args = [&["--site", "lab"][..], &keys.args()].concat();
    let _worker = spawn("pour-inference", hub, &site_client, &worker_args);
    let sim = |cell: &str, container: &str| {
        let mut args = vec!["sim".to_owned()];
        args.extend(client_of(&if cell == "c1" { &c1 } else { &c2 }.hub_addr));
        args.into_iter()
            .chain(
                [
                    "--site",
                    "lab",
                    "--cells",
                    cell,
                    "--containers",
                    container,
                    "--repeat-after",
                    "1",
                ]
                .map(String::from),
            )
            .chain(keys.args().map(String::from))
            .collect::<Vec<_>>()
    };
    let c1_args = sim("c1", "1");
    let _cell1 = spawn("pour-edge", c1.leaf_ns.as_deref(), &c1_args, &[]);
    let c2_args = sim("c2", "2");
    let _cell2 = spawn("pour-edge", c2.leaf_ns.as_deref(), &c2_args, &[]);
    let _gateway = spawn(
        "pour-web",
        gw.leaf_ns.as_deref(),
        &client_of(&gw.hub_addr),
        &["--site", "lab", "--http", "127.0.0.1:8080"],
    );

    let session = operator_session(&operator).await;
    let site = SiteWatch::start(&session, "lab").await.unwrap();
    let watch1 = Watch::start(&session, &CellId::new("lab", "c1").unwrap())
        .await
        .unwrap();
    let (tx, _ended) = tokio::sync::mpsc::unbounded_channel();
    let pilot = pour_e2e::brisk_pilot(&session, tx).await;

    // Cell 1 pours, liquid flowing; the gateway sees both cells.
    let flowing = wait_for(Duration::from_secs(90), || {
        let t = watch1.truth()?;
        let s = watch1.status()?;
        (t.flow_ml_s > 5.0 && t.tilt_deg > 30.0 && s.state == PourState::Pouring as i32)
            .then_some(t)
    })
    .await
    .expect("c1 pours");
    assert_eq!(
        gateway_live(gw.leaf_ns.as_deref().unwrap(), "c2"),
        Some(true)
    );
    drop(pilot);
    lab.set_link(&c1, false).unwrap();
    let cut = Instant::now();
    println!("cut c1's link at tilt {:.1} deg", flowing.tilt_deg);

    // The service loses c1's sensors and faults its pour; c2 carries on.
    let faulted = wait_for(Duration::from_secs(5), || {
        let s = watch1.status()?;
        (s.state == PourState::Fault as i32).then_some(s.fault_reason)
    })
    .await
    .expect("the service faults c1's pour when its sensors go silent");
    println!(
        "c1: {faulted} ({} ms after the cut)",
        cut.elapsed().as_millis()
    );
    tokio::time::sleep(Duration::from_secs(12)).await;
    let gap = site
        .heard
        .lock()
        .unwrap()
        .longest_gap("c2", cut, Instant::now());
    println!(
        "c2: longest gap in estimates while c1 was cut {} ms",
        gap.as_millis()
    );
    assert!(gap < Duration::from_secs(1), "c2 was affected: {gap:?}");
    let gw_ns = gw.leaf_ns.as_deref().unwrap();
    assert_eq!(
        gateway_live(gw_ns, "c2"),
        Some(true),
        "the gateway shows c2 live"
    );
    assert_eq!(
        gateway_live(gw_ns, "c1"),
        Some(false),
        "the gateway shows c1 stale"
    );

    // The link returns: c1 rejoins, and its agent tells of the deadman stop
    // that ended the pour while nobody could reach it.
    lab.set_link(&c1, true).unwrap();
    let restored = Instant::now();
    let rejoined = wait_for(Duration::from_secs(60), || {
        let h = site.heard.lock().ok()?;
        h.estimates
            .get("c1")?
            .last()
            .filter(|t| **t > restored)
            .map(|t| *t - restored)
    })
    .await
    .expect("c1's estimates come back after the link does");
    println!(
        "c1 rejoined {} ms after the link came back",
        rejoined.as_millis()
    );
    let deadman = wait_for(Duration::from_secs(10), || {
        let s = watch1.seen.lock().ok()?;
        s.agent.as_ref()?["counters"]["bridge"]["deadman_stops"]
            .as_u64()
            .filter(|n| *n >= 1)
    })
    .await;
    assert!(
        deadman.is_some(),
        "c1's bridge counts a deadman stop: {:?}",
        watch1.seen.lock().unwrap().agent
    );
    let upright = wait_for(Duration::from_secs(10), || {
        watch1
            .truth()
            .filter(|t| t.flow_ml_s == 0.0 && t.tilt_deg < 5.0)
    })
    .await;
    assert!(
        upright.is_some(),
        "c1's bottle is upright and the flow has ended"
    );
    let live = wait_for(Duration::from_secs(10), || {
        gateway_live(gw_ns, "c1").filter(|l| *l)
    })
    .await;
    assert!(live.is_some(), "the gateway shows c1 live again");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_worker_cut_off_loses_its_cells_to_the_other_soon_after_its_lease() {
    let mut lab = Lab::new(&format!("pw{}", std::process::id() % 100_000), 214)
        .expect("making network namespaces (this test needs root and iproute2)");
    let w1 = lab.attach(Some("w1")).unwrap();
    let w2 = lab.attach(Some("w2")).unwrap();
    let cells = lab.attach(Some("cells")).unwrap();
    let operator = lab.attach(None).unwrap();
    let _router = lab.start_router(&operator).await;
    let keys = pour_e2e::CommandKeys::new("lab", &["c1", "c2", "c3", "c4"]);
    let worker_config = pour_e2e::repo().join("deploy/zenoh/worker.json5");
    let worker = |link: &pour_e2e::netns::Link, id: &str| {
        let mut args = vec![
            "--config".to_owned(),
            worker_config.to_string_lossy().into_owned(),
        ];
        args.extend(client_of(&link.hub_addr));
        args.extend(["--site", "lab", "--worker-id", id].map(String::from));
        args.extend(keys.args().map(String::from));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        Child::spawn_program(&binary("pour-inference"), &args, link.leaf_ns.as_deref())
    };
    let _w1 = worker(&w1, "w-1");
    let _w2 = worker(&w2, "w-2");
    let mut sim = vec!["sim".to_owned()];
    sim.extend(client_of(&cells.hub_addr));
    sim.extend(
        [
            "--site",
            "lab",
            "--cells",
            "c1,c2,c3,c4",
            "--containers",
            "1,2,4,5",
        ]
        .map(String::from),
    );
    sim.extend(keys.args().map(String::from));
    let sim: Vec<&str> = sim.iter().map(String::as_str).collect();
    let _cells = Child::spawn_program(&binary("pour-edge"), &sim, cells.leaf_ns.as_deref());
    let session = operator_session(&operator).await;
    let site = SiteWatch::start(&session, "lab").await.unwrap();

    // Both workers serve; find w-1's cells.
    let of_w1 = wait_for(Duration::from_secs(60), || {
        let h = site.heard.lock().ok()?;
        let workers: Vec<String> = ["c1", "c2", "c3", "c4"]
            .iter()
            .map(|c| h.last_status(c).map(|s| s.worker))
            .collect::<Option<_>>()?;
        let mine: Vec<String> = ["c1", "c2", "c3", "c4"]
            .iter()
            .zip(&workers)
            .filter(|(_, w)| *w == "w-1")
            .map(|(c, _)| c.to_string())
            .collect();
        (workers.iter().any(|w| w == "w-2") && !mine.is_empty()).then_some(mine)
    })
    .await
    .expect("both workers serve cells");
    lab.set_link(&w1, false).unwrap();
    let cut = Instant::now();
    for c in &of_w1 {
        let moved = wait_for(Duration::from_secs(12), || {
            let h = site.heard.lock().ok()?;
            h.statuses
                .get(c.as_str())?
                .iter()
                .find(|(t, s)| *t > cut && s.worker == "w-2")
                .map(|(t, _)| *t - cut)
        })
        .await
        .unwrap_or_else(|| panic!("{c} did not move to w-2"));
        let gap = site.heard.lock().unwrap().longest_gap(
            c,
            cut,
            cut + moved + Duration::from_millis(500),
        );
        println!(
            "{c}: served by w-2 {} ms after w-1's link was cut (estimates stopped for {} ms)",
            moved.as_millis(),
            gap.as_millis()
        );
        // The router drops w-1 after its 800 ms lease, then clears it up
        // (measured: lease + about 2.5 s); the default 10 s lease would
        // leave the cell unserved for over 10 s.
        assert!(moved < Duration::from_secs(5), "{c}: {moved:?}");
    }
}
