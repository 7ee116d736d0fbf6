//! The one way an agent stops: Ctrl-C. Async agents take it as a future
//! ([`ctrl_c`]); a blocking agent runs on its own thread through
//! [`on_thread`], which turns that same future into the flag its loop polls.
//! Either way the agent then finishes its work and returns its report.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};

/// Resolves at Ctrl-C (or at once if it cannot be listened for, so the
/// agent stops rather than running unstoppable).
///
/// The first call replaces the default Ctrl-C handler for good, so call it
/// once the agent runs: until then Ctrl-C ends the process.
pub async fn ctrl_c() {
    if let Err(e) = tokio::signal::ctrl_c().await {
        tracing::error!("listening for Ctrl-C: {e}");
    }
}

/// Runs `agent` on a thread of its own (`what` names it) until it returns
/// or Ctrl-C sets the flag it polls, and hands back what it returned.
pub async fn on_thread<T, F>(what: &str, agent: F) -> Result<T>
where
    T: Send + 'static,
    F: FnOnce(&AtomicBool) -> Result<T> + Send + 'static,
{
    let stop = Arc::new(AtomicBool::new(false));
    let worker = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name(format!("pour-{what}"))
            .spawn(move || agent(&stop))
            .with_context(|| format!("starting the {what} thread"))?
    };
    let waiter = tokio::task::spawn_blocking(move || worker.join());
    tokio::pin!(waiter);
    let joined = tokio::select! {
        joined = &mut waiter => joined,
        () = ctrl_c() => {
            stop.store(true, Ordering::Relaxed);
            waiter.await
        }
    };
    joined
        .with_context(|| format!("joining the {what} thread"))?
        .map_err(|_| anyhow::anyhow!("the {what} thread panicked"))?
}
