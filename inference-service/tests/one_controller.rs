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
