//! The output side of the shell: what the workers produce goes out on the
//! cell's keys (estimates, statuses, profiles, robot commands), and each
//! ended pour into the pour log (and, sharded, to the other workers' logs).
//!
//! Robot commands are signed here with the cell's command key
//! (`pour_proto::auth`), and never wait behind the pour log: SQLite writes
//! run on a thread of their own. Nor do they wait behind the estimates: they
//! come on a lane of their own ([`Outputs`]), which is emptied first.

use std::collections::HashSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};

use pour_proto::auth::{self, Keyring};
use pour_proto::keys::{self, CellId, Stream};
use pour_proto::v1::{PourCommand, PourState, PourStatus};
use pour_zenoh::zenoh::{Session, Wait};
use pour_zenoh::{encode, now_ns};
use tokio::sync::mpsc::{UnboundedReceiver, UnboundedSender, unbounded_channel};
use tokio::task::JoinHandle;

use crate::declared::Publishers;
use crate::engine::{Outbound, PourSummary};
use crate::pourlog::{PourLog, to_record};
use crate::router::Router;

type Output = (CellId, Outbound);

/// Where the workers' outputs go: robot commands on a lane of their own.
#[derive(Debug, Clone)]
pub(crate) struct Outputs {
    commands: UnboundedSender<Output>,
    rest: UnboundedSender<Output>,
}

/// The publication task's ends of [`Outputs`].
pub(crate) struct Inputs {
    commands: UnboundedReceiver<Output>,
    rest: UnboundedReceiver<Output>,
    /// A command went out last: one other output may go next.
    owed: bool,
}

impl Outputs {
    pub(crate) fn channel() -> (Outputs, Inputs) {
        let (commands, commands_rx) = unbounded_channel();
        let (rest, rest_rx) = unbounded_channel();
        let inputs = Inputs {
            commands: commands_rx,
            rest: rest_rx,
            owed: false,
        };
        (Outputs { commands, rest }, inputs)
    }

    /// Err once the publication task has gone.
    pub(crate) fn send(&self, out: Output) -> Result<(), ()> {
        let lane = match out.1 {
            Outbound::Robot(_) => &self.commands,
            _ => &self.rest,
        };
        lane.send(out).map_err(|_| ())
    }
}

impl Inputs {
    /// The next output: a robot command before anything queued, but never
    /// two in a row while something else waits. A command waits behind one
    /// output at most, and the stops repeated to bridges that never answer
    /// (hundreds of cells, 20 a second each) cannot starve the estimates.
    async fn recv(&mut self) -> Option<Output> {
        if std::mem::take(&mut self.owed)
            && let Ok(o) = self.rest.try_recv()
        {
            return Some(o);
        }
        tokio::select! {
            biased;
            Some(c) = self.commands.recv() => {
                self.owed = true;
                Some(c)
            }
            Some(o) = self.rest.recv() => Some(o),
            else => None,
        }
    }
}

/// Publishes the workers' outputs until every worker has gone.
pub(crate) fn spawn(
    session: Session,
    log: Arc<Mutex<PourLog>>,
    router: Arc<Router>,
    sharded: bool,
    command_keys: Option<Arc<Keyring>>,
    log_failures: Arc<AtomicU64>,
    mut outputs: Inputs,
) -> JoinHandle<()> {
    let pour_logger = spawn_pour_logger(session.clone(), log, sharded, log_failures);
    tokio::spawn(async move {
        let mut publishers = Publishers::default();
        let mut signer = Signer::new(command_keys);
        // Pours noted in the log as running (until they end).
        let mut running = HashSet::new();
        while let Some((cell, out)) = outputs.recv().await {
            let (stream, bytes) = match out {
                Outbound::Estimate(m) => (Stream::EstHeight, encode(&m.into_message())),
                Outbound::Status(m) => {
                    router.own_status(&cell, &m);
                    let pour = (cell.clone(), m.pour_id, m.pour_started_ns);
                    if m.state == PourState::Pouring as i32 && running.insert(pour) {
                        log_job(&pour_logger, LogJob::Running(cell.clone(), m.clone()));
                    }
                    (Stream::Status, encode(&m))
                }
                Outbound::Profile(m) => (Stream::Profile, encode(&m)),
                Outbound::Robot(m) => (Stream::Cmd, signer.encode(&cell, m)),
                Outbound::PourEnded(summary) => {
                    let s = &summary.status;
                    running.remove(&(cell.clone(), s.pour_id, s.pour_started_ns));
                    log_job(&pour_logger, LogJob::Ended(cell, summary));
                    continue;
                }
            };
            publishers.put(&session, &cell, stream, bytes).await;
        }
    })
}

/// Signs robot commands with their cell's key, when the service has keys.
struct Signer {
    keys: Option<Arc<Keyring>>,
    warned: HashSet<CellId>,
}

impl Signer {
    fn new(keys: Option<Arc<Keyring>>) -> Self {
        Self {
            keys,
            warned: HashSet::new(),
        }
    }

    fn encode(&mut self, cell: &CellId, mut cmd: PourCommand) -> Vec<u8> {
        if let Some(keys) = &self.keys {
            match keys.get(cell) {
                Some(key) => auth::sign(&mut cmd, cell, key),
                None if self.warned.insert(cell.clone()) => {
                    tracing::error!(%cell, "no command key for this cell: its robot will refuse every command");
                }
                None => {}
            }
        }
        encode(&cmd)
    }
}

/// What the pour log's thread writes.
enum LogJob {
    /// A pour began: noted as running until it ends.
    Running(CellId, PourStatus),
    Ended(CellId, PourSummary),
}

fn log_job(logger: &mpsc::Sender<LogJob>, job: LogJob) {
    if logger.send(job).is_err() {
        tracing::error!("the pour log's thread has gone");
    }
}

/// The pour log's own thread: notes running pours, records each ended one
/// and, `sharded`, sends it to the other workers' logs too.
fn spawn_pour_logger(
    session: Session,
    log: Arc<Mutex<PourLog>>,
    sharded: bool,
    failures: Arc<AtomicU64>,
) -> mpsc::Sender<LogJob> {
    let (tx, rx) = mpsc::channel::<LogJob>();
    let spawned = std::thread::Builder::new()
        .name("pour-log".into())
        .spawn(move || {
            while let Ok(job) = rx.recv() {
                match job {
                    LogJob::Running(cell, status) => {
                        let log = log
                            .lock()
                            .unwrap_or_else(std::sync::PoisonError::into_inner);
                        if let Err(e) = log.note_running(&cell.to_string(), &status) {
                            tracing::warn!(%cell, "pour log: noting a running pour: {e}");
                        }
                    }
                    LogJob::Ended(cell, summary) => {
                        log_pour(&session, &log, sharded, &cell, &summary, &failures)
                    }
                }
            }
        });
    if let Err(e) = spawned {
        tracing::error!("starting the pour log's thread: {e}");
    }
    tx
}

/// Attempts at writing one pour record before it counts as lost.
const LOG_ATTEMPTS: u32 = 3;

fn log_pour(
    session: &Session,
    log: &Mutex<PourLog>,
    sharded: bool,
    cell: &CellId,
    summary: &PourSummary,
    failures: &AtomicU64,
) {
    let ended_ns = now_ns();
    for attempt in 1..=LOG_ATTEMPTS {
        let log = log
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        match log.record(&cell.to_string(), summary, ended_ns) {
            Ok(_) => break,
            Err(e) if attempt < LOG_ATTEMPTS => {
                tracing::warn!(%cell, attempt, "pour log: {e}; retrying");
                drop(log);
                std::thread::sleep(std::time::Duration::from_millis(50 * u64::from(attempt)));
            }
            Err(e) => {
                failures.fetch_add(1, Ordering::Relaxed);
                tracing::error!(%cell, "pour log: {e}; the pour record is lost here");
            }
        }
    }
    if sharded {
        let record = encode(&to_record(summary, ended_ns));
        if let Err(e) = session.put(keys::pour_record(cell), record).wait() {
            tracing::warn!(%cell, "publishing the pour record: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_command_overtakes_the_queue_and_a_flood_of_them_starves_nothing() {
        let (out, mut inputs) = Outputs::channel();
        let cell = CellId::new("lab", "c1").unwrap();
        let send = |command: bool| {
            let o = match command {
                true => Outbound::Robot(PourCommand::default()),
                false => Outbound::Status(PourStatus::default()),
            };
            out.send((cell.clone(), o)).unwrap();
        };
        [false, false, false, true, true, true]
            .into_iter()
            .for_each(send);
        let mut order = Vec::new();
        for _ in 0..6 {
            let (_, o) = inputs.recv().await.unwrap();
            order.push(matches!(o, Outbound::Robot(_)));
        }
        assert_eq!(order, [true, false, true, false, true, false]);
        drop(out);
        assert!(
            inputs.recv().await.is_none(),
            "closed once every sender has gone"
        );
    }
}
