//! One controller per cell: a service refuses to start where another one
//! already commands the same cells. A sharded worker needs an id no live
//! worker has, and no unsharded service may serve its site; an unsharded
//! service needs a site without sharded workers, and says it is there.

use std::time::Duration;

use pour_proto::keys;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::liveliness::LivelinessToken;

use crate::error::{ServiceError, zerr};

/// How long the site is asked for live tokens.
const ASK: Duration = Duration::from_millis(500);

/// Whether any liveliness token matching `key` is live.
async fn live(session: &Session, key: &str) -> Result<Option<String>, ServiceError> {
    let replies = session
        .liveliness()
        .get(key)
        .timeout(ASK)
        .await
        .map_err(zerr)?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            return Ok(Some(sample.key_expr().as_str().to_owned()));
        }
    }
    Ok(None)
}

/// Checks that `worker` (sharded) or this unsharded service may serve
/// `site`; an unsharded service gets a token that tells later workers so.
pub(crate) async fn claim(
    session: &Session,
    site: &str,
    worker: Option<&str>,
) -> Result<Option<LivelinessToken>, ServiceError> {
    let unsharded = keys::unsharded_services_of_site(site)?;
    match worker {
        Some(me) => {
            let same_id = keys::worker_liveliness(site, me)?;
            let (twin, alone) = tokio::join!(live(session, &same_id), live(session, &unsharded));
            if twin?.is_some() {
                return Err(ServiceError::Conflict(format!(
                    "worker id {me:?} is already live on site {site:?}: two workers of one id \
                     would both command its cells (give each its own --worker-id)"
                )));
            }
            if let Some(other) = alone? {
                return Err(ServiceError::Conflict(format!(
                    "an unsharded service serves site {site:?} ({other}): stop it, or run it \
                     sharded, before this worker starts"
                )));
            }
            Ok(None)
        }
        None => {
            let workers = keys::workers_of_site(site)?;
            let (sharded, alone) = tokio::join!(live(session, &workers), live(session, &unsharded));
            if let Some(other) = sharded?.or(alone?) {
                return Err(ServiceError::Conflict(format!(
                    "site {site:?} is served already ({other}): an unsharded service beside it \
                     would command the same cells"
                )));
            }
            let id = format!(
                "{}-{}",
                std::process::id(),
                pour_zenoh::now_ns() / 1_000_000
            );
            let token = session
                .liveliness()
                .declare_token(keys::unsharded_service(site, &id)?)
                .await
                .map_err(zerr)?;
            Ok(Some(token))
        }
    }
}
