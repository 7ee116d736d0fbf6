//! One controller per cell (issue 26, point 9): a second worker with a live
//! worker's id, an unsharded service beside sharded workers, and a sharded
//! worker beside an unsharded service are each refused at start, with a
//! message that says what to change; a worker of another id joins.

use std::path::PathBuf;
use std::time::Duration;

use pour_inference::error::ServiceError;
use pour_inference::service::{self, ServiceConfig};

fn cfg(worker: Option<&str>) -> ServiceConfig {
    ServiceConfig {
        site: Some("lab".into()),
        model: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx"),
        worker: worker.map(str::to_owned),
        ..ServiceConfig::default()
    }
}

fn conflict(r: Result<service::Service, ServiceError>) -> String {
    match r {
        Err(ServiceError::Conflict(why)) => why,
        Err(e) => panic!("refused for another reason: {e}"),
        Ok(_) => panic!("started beside a controller of the same cells"),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_second_controller_of_the_same_cells_is_refused_at_start() {
    let (a, b) = pour_zenoh::loopback_pair().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let w1 = service::start(a.clone(), cfg(Some("w-1")))
        .await
        .expect("w-1 starts");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let why = conflict(service::start(b.clone(), cfg(Some("w-1"))).await);
    assert!(
        why.contains("already live") && why.contains("--worker-id"),
        "{why}"
    );
    let why = conflict(service::start(b.clone(), cfg(None)).await);
    assert!(why.contains("served already"), "{why}");
    let w2 = service::start(b.clone(), cfg(Some("w-2")))
        .await
        .expect("another id joins");
    drop((w1, w2));
    // The workers gone, an unsharded service takes the site, and then no
    // sharded worker may start beside it.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let alone = service::start(a.clone(), cfg(None))
        .await
        .expect("unsharded starts");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let why = conflict(service::start(b.clone(), cfg(Some("w-3"))).await);
    assert!(why.contains("unsharded service serves"), "{why}");
    drop(alone);
}

#[tokio::test(flavor = "multi_thread")]
async fn of_controllers_started_at_once_one_runs() {
    let (a, b) = pour_zenoh::loopback_pair().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (x, y, z) = tokio::join!(
        service::start(a.clone(), cfg(Some("w-1"))),
        service::start(b.clone(), cfg(Some("w-1"))),
        service::start(b.clone(), cfg(None)),
    );
    let running = [x.is_ok(), y.is_ok(), z.is_ok()];
    let refused: Vec<String> = [x, y, z]
        .into_iter()
        .filter_map(Result::err)
        .map(|e| e.to_string())
        .collect();
    println!("started at once: running {running:?}; refused: {refused:?}");
    assert_eq!(running.iter().filter(|r| **r).count(), 1, "{refused:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_older_claim_heard_later_makes_the_newer_give_up_within_a_second() {
    let (a, b) = pour_zenoh::loopback_pair().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let w1 = service::start(a.clone(), cfg(Some("w-1")))
        .await
        .expect("w-1 starts");
    // What a site's other half shows when a partition heals: a claim of the
    // same id, made before this one.
    let older = pour_proto::keys::worker_claim("lab", "w-1", "0000000000001-00").unwrap();
    let heard = std::time::Instant::now();
    let _rival = b.liveliness().declare_token(older).await.unwrap();
    let why = tokio::time::timeout(Duration::from_secs(1), w1.lost())
        .await
        .expect("the newer claim gave up within 1 s");
    println!("gave up after {:?}: {why}", heard.elapsed());
    assert!(why.contains("already live"), "{why}");
    // A newer rival changes nothing for the older.
    let w2 = service::start(a.clone(), cfg(Some("w-2"))).await.unwrap();
    let newer = pour_proto::keys::worker_claim("lab", "w-2", "9999999999999-00").unwrap();
    let _late = b.liveliness().declare_token(newer).await.unwrap();
    let kept = tokio::time::timeout(Duration::from_millis(500), w2.lost()).await;
    assert!(kept.is_err(), "the older claim kept its cells");
}
