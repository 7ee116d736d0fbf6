//! Publishing on declared key expressions, the one way every agent
//! publishes its streams: a declared key expression travels as a number and
//! lets receivers cache its routes, so a message's key is not parsed and
//! matched against every subscription each time.

use anyhow::Result;
use pour_zenoh::zenoh::pubsub::Publisher;
use pour_zenoh::zenoh::{Session, Wait};

/// A publisher on a declared key expression.
pub fn declared_publisher(session: &Session, key: String) -> Result<Publisher<'static>> {
    let ke = session
        .declare_keyexpr(key)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring a key expression: {e}"))?;
    session
        .declare_publisher(ke)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring a publisher: {e}"))
}
