//! SIGKILLs of a lone worker mid-pour (issue 26, points 12, 13). A site of
//! one `pour-inference` worker with a pour log and one simulated cell
//! (`pour-edge sim`), as processes behind this test's router; again and
//! again a pour starts and the worker is killed while liquid flows. Each
//! time the robot halts by its deadman within 300 ms of the kill, and the
//! worker restarted under the same id records every pour it left as aborted:
//! N kills, N aborted pours in its log. `POUR_KILLS` sets N (CI: 5; `make
//! soak`: 100).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_e2e::{Child, CommandKeys, Watch, wait_for};
use pour_inference::pourlog::PourLog;
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{PourState, RobotState, TargetReply, TargetRequest};
use pour_zenoh::{decode, encode};

fn kills() -> usize {
    std::env::var("POUR_KILLS")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(5)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_worker_killed_mid_pour_stops_the_robot_and_logs_the_pour_as_aborted() {
    let n = kills();
    let (router, endpoint) = pour_e2e::router_here().await;
    let client = pour_e2e::client_of(&endpoint);
    let keys = CommandKeys::new("lab", &["c1"]);
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("pours.db");
    let worker_args: Vec<&str> = [
        &client[..],
        &[
            "--site",
            "lab",
            "--worker-id",
            "w-1",
            "--pour-log",
            db.to_str().unwrap(),
        ],
        &keys.args(),
    ]
    .concat();
    let _sim = Child::spawn(
        "pour-edge",
        &[
            &["sim"][..],
            &client,
            &keys.args(),
            &[
                "--site",
                "lab",
                "--cells",
                "c1",
                "--containers",
                "1",
                "--repeat-after",
                "1",
            ],
        ]
        .concat(),
    );
    let cell = CellId::new("lab", "c1").unwrap();
    let watch = Watch::start(&router, &cell).await.unwrap();
    let robot: Arc<Mutex<Vec<(Instant, RobotState)>>> = Arc::default();
    let r = robot.clone();
    let _robot = router
        .declare_subscriber(cell.stream(Stream::Robot))
        .callback(move |s| {
            if let Ok(state) = decode::<RobotState>("robot", s.payload()) {
                r.lock().unwrap().push((Instant::now(), state));
            }
        })
        .await
        .unwrap();
    let flowing = || watch.truth().is_some_and(|g| g.flow_ml_s > 1.0);
    let mut halts = Vec::new();
    for i in 0..n {
        let mut worker = Child::spawn("pour-inference", &worker_args);
        let spawned = Instant::now();
        // The worker serves the cell (after its warm-up) and the cell is still.
        let ready = wait_for(Duration::from_secs(30), || {
            let served = {
                let seen = watch.seen.lock().unwrap();
                seen.status
                    .iter()
                    .any(|(t, s)| *t > spawned && s.worker == "w-1")
            };
            let upright = watch
                .truth()
                .is_some_and(|g| g.tilt_deg < 0.5 && g.in_flight_ml == 0.0);
            (served && upright).then_some(())
        })
        .await;
        // The simulated cell empties the target and refills the bottle a
        // second after the arm is upright.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        assert!(
            ready.is_some(),
            "kill {i}: the restarted worker serves the cell"
        );
        let req = TargetRequest::start_at_h_air_mm(40.0);
        let replies = router
            .get(cell.queryable(Queryable::Target))
            .payload(encode(&req))
            .timeout(Duration::from_secs(3))
            .await
            .unwrap();
        let reply = replies.recv_async().await.expect("a target reply");
        let reply: TargetReply = decode("target", reply.result().unwrap().payload()).unwrap();
        assert!(reply.accepted, "kill {i}: {reply:?}");
        wait_for(Duration::from_secs(10), || flowing().then_some(()))
            .await
            .unwrap_or_else(|| panic!("kill {i}: the pour flows"));
        tokio::time::sleep(Duration::from_millis(500)).await;
        let killed = Instant::now();
        worker.kill();
        let halted = wait_for(Duration::from_secs(3), || {
            let states = robot.lock().unwrap();
            states
                .iter()
                .find(|(t, s)| *t > killed && !s.moving)
                .map(|(t, _)| *t - killed)
        })
        .await
        .unwrap_or_else(|| panic!("kill {i}: the robot never reported itself still"));
        println!(
            "kill {i}: robot halted {} ms after the SIGKILL",
            halted.as_millis()
        );
        halts.push(halted);
    }
    // Restarted once more, the worker records the last pour it left too.
    let mut worker = Child::spawn("pour-inference", &worker_args);
    let spawned = Instant::now();
    wait_for(Duration::from_secs(30), || {
        let seen = watch.seen.lock().unwrap();
        seen.status
            .iter()
            .any(|(t, s)| *t > spawned && s.worker == "w-1")
            .then_some(())
    })
    .await
    .expect("the last restart serves the cell");
    worker.kill();
    let log = PourLog::open(&db).unwrap();
    let rows = log.query(Some("lab/c1"), 0, i64::MAX, 1000).unwrap();
    let aborted = rows.iter().filter(|r| r.outcome == "aborted").count();
    let worst = halts.iter().max().unwrap();
    println!(
        "{n} kills: worst halt {} ms; {aborted} of {n} pours logged as aborted",
        worst.as_millis()
    );
    assert!(*worst <= Duration::from_millis(300), "{halts:?}");
    assert_eq!(aborted, n, "{rows:?}");
    assert!(
        rows.iter()
            .all(|r| r.outcome != PourState::Pouring.as_str_name()),
        "{rows:?}"
    );
}
