//! One controller per cell. A sharded worker claims its worker id, an
//! unsharded service its whole site, each by a liveliness token named by
//! its instance: the start time in ms and a nonce, so that names order
//! oldest first. Where two claims collide (the same worker id twice, or an
//! unsharded service beside any sharded worker), the older one wins, and
//! both sides decide it alike from the two names:
//!
//! - at start, a process declares its claim and waits `SETTLE`, long enough
//!   to hear every claim made before its own, and refuses to start when an
//!   older rival is live: of processes started at once, one runs;
//! - later (two halves of a site that meet again after a partition), the
//!   newer one hears the older claim, stops publishing at once and reports
//!   the loss (`Claim::lost`), so that its binary exits.

use std::time::Duration;

use pour_proto::keys;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::liveliness::LivelinessToken;
use pour_zenoh::zenoh::pubsub::Subscriber;
use pour_zenoh::zenoh::sample::SampleKind;
use tokio::sync::watch;

use crate::error::{ServiceError, zerr};

/// How long a new claim waits to hear older ones.
pub const SETTLE: Duration = Duration::from_millis(300);

/// A live claim; dropping it gives the cells up.
#[derive(Debug)]
pub struct Claim {
    /// This process's instance name (also in its commands' issuer).
    pub instance: String,
    lost: watch::Receiver<Option<String>>,
    _token: LivelinessToken,
    _rivals: Vec<Subscriber<()>>,
}

impl Claim {
    /// Why the claim was lost to an older one, once it is.
    pub async fn lost(&self) -> String {
        let mut rx = self.lost.clone();
        let why = rx
            .wait_for(Option::is_some)
            .await
            .map(|why| why.clone().unwrap_or_default());
        match why {
            Ok(why) => why,
            Err(_) => std::future::pending().await,
        }
    }
}

/// A name that orders by start time, unique by its nonce.
fn new_instance() -> Result<String, ServiceError> {
    let nonce = pour_proto::auth::CommandKey::generate()
        .map_err(|e| ServiceError::Conflict(format!("no nonce for the claim: {e}")))?;
    let ms = pour_zenoh::now_ns() / 1_000_000;
    Ok(format!("{ms:013}-{}", &nonce.to_hex()[..16]))
}

/// What to tell the operator when `rival` (a claim's key) is older.
fn conflict(site: &str, worker: Option<&str>, rival: &str) -> String {
    match worker {
        Some(_) if rival.contains("/unsharded/") => format!(
            "an unsharded service serves site {site:?} ({rival}): stop it, or run it \
             sharded, before this worker starts"
        ),
        Some(me) => format!(
            "worker id {me:?} is already live on site {site:?} ({rival}): two workers of \
             one id would both command its cells (give each its own --worker-id)"
        ),
        None => format!(
            "site {site:?} is served already ({rival}): an unsharded service beside it \
             would command the same cells"
        ),
    }
}

/// Claims `worker`'s cells (sharded) or the whole site (unsharded), and
/// watches for older rivals from then on.
pub(crate) async fn claim(
    session: &Session,
    site: &str,
    worker: Option<&str>,
) -> Result<Claim, ServiceError> {
    let instance = new_instance()?;
    let (mine, rivals) = match worker {
        Some(me) => (
            keys::worker_claim(site, me, &instance)?,
            keys::worker_claims(site, Some(me))?,
        ),
        None => (
            keys::unsharded_service(site, &instance)?,
            keys::worker_claims(site, None)?,
        ),
    };
    let (tx, lost) = watch::channel(None);
    let mut subscribers = Vec::new();
    for pattern in [rivals, keys::unsharded_services_of_site(site)?] {
        let (tx, me) = (tx.clone(), instance.clone());
        let (site, worker) = (site.to_owned(), worker.map(str::to_owned));
        let sub = session
            .liveliness()
            .declare_subscriber(pattern)
            .history(true)
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let older = keys::instance_of_claim(key).is_some_and(|i| i < me.as_str());
                if sample.kind() == SampleKind::Put && older {
                    let why = conflict(&site, worker.as_deref(), key);
                    tx.send_if_modified(|l| l.is_none() && l.replace(why).is_none());
                }
            })
            .await
            .map_err(zerr)?;
        subscribers.push(sub);
    }
    let token = session
        .liveliness()
        .declare_token(mine)
        .await
        .map_err(zerr)?;
    tokio::time::sleep(SETTLE).await;
    if let Some(why) = lost.borrow().clone() {
        return Err(ServiceError::Conflict(why));
    }
    Ok(Claim {
        instance,
        lost,
        _token: token,
        _rivals: subscribers,
    })
}
