//! Publishing on declared key expressions, the one way every agent
//! publishes its streams: a declared key expression travels as a number and
//! lets receivers cache its routes, so a message's key is not parsed and
//! matched against every subscription each time.

use anyhow::Result;
use pour_proto::keys::CellId;
use pour_sim::wire::WireMessage;
use pour_zenoh::zenoh::pubsub::Publisher;
use pour_zenoh::zenoh::{Session, Wait};

use crate::wire;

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

/// One cell's [`wire::STREAMS`], each on its declared publisher: what a
/// simulated or replayed cell publishes.
#[derive(Debug)]
pub struct StreamPublishers([Publisher<'static>; 4]);

impl StreamPublishers {
    pub fn declare(session: &Session, cell: &CellId) -> Result<Self> {
        let [audio, ft, scale, truth] = wire::STREAMS.map(|s| cell.stream(s));
        Ok(Self([
            declared_publisher(session, audio)?,
            declared_publisher(session, ft)?,
            declared_publisher(session, scale)?,
            declared_publisher(session, truth)?,
        ]))
    }

    /// Publishes `msg` on its stream's key.
    pub fn put(&self, msg: &WireMessage) -> Result<(), pour_zenoh::zenoh::Error> {
        self.0[wire::slot(msg)].put(wire::encode(msg)).wait()
    }
}
