//! What the edge agents' Zenoh tests share.

use std::sync::{Arc, Mutex};

use pour_zenoh::decode;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;

/// Every sample published on `key`, decoded as `M`, in arrival order. The
/// subscriber collects for as long as it is kept; a payload that does not
/// decode fails the test with what arrived on which key.
pub async fn collect<M>(session: &Session, key: String) -> (Arc<Mutex<Vec<M>>>, Subscriber<()>)
where
    M: prost::Message + Default + Send + 'static,
{
    let got: Arc<Mutex<Vec<M>>> = Arc::default();
    let sink = got.clone();
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |s| {
            sink.lock()
                .unwrap()
                .push(decode(&key, s.payload()).unwrap())
        })
        .await
        .unwrap();
    (got, sub)
}
