//! `pour-edge load`: many live cells from a few pours, to measure what the
//! inference service can carry. The pours are simulated once at start-up (or
//! read from recordings) and replayed in real time by one thread, every cell
//! at its own phase so their hops spread over each 16 ms. Each message is
//! published the moment its newest sample would have been acquired, so the
//! service's acquisition-to-estimate latency is what a real cell would see.
//! `--ramp-s` brings the cells in one after another over that time instead
//! of all at once; each cell declares its publishers and liveliness token
//! when it starts, so the Zenoh declarations are spread over the ramp too.

use std::collections::{BinaryHeap, HashMap};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use pour_proto::keys::{self, CellId, Queryable, Stream};
use pour_recording::{PourRecording, PourWriter, Recording};
use pour_sim::dataset;
use pour_sim_io::record::record_pour;
use pour_zenoh::zenoh::{Session, Wait};
use pour_zenoh::{encode, now_ns};

use crate::args::{SiteArgs, numbered_cells};
use crate::publisher::StreamPublishers;
use crate::replay::{Player, Timeline};
use crate::shutdown;

/// The flags of `pour-edge load`.
#[derive(clap::Args, Debug)]
pub struct LoadArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    /// Number of cells to publish.
    #[arg(long, default_value_t = 100)]
    pub cells: usize,
    /// Cell id prefix.
    #[arg(long, default_value = "load")]
    pub prefix: String,
    /// Distinct pours to replay (simulated at start-up, ~0.3 s each).
    #[arg(long, default_value_t = 4)]
    pub pours: usize,
    /// Replay these recordings (a directory of `.mcap` pours) instead.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// Also publish the simulator's ground truth.
    #[arg(long)]
    pub truth: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Seed of the simulated pours.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Start the cells one after another over this many seconds (default:
    /// all at once). A service hears a new cell for half a second before it
    /// serves it and declares its keys; a thousand new cells at once keep its
    /// Zenoh receive thread matching keys (`Resource::get_matches`) and it
    /// never catches up.
    #[arg(long, default_value_t = 0.0)]
    pub ramp_s: f64,
    /// Zenoh sessions to publish from, the cells dealt out over them in
    /// turn: a site's agents each have their own, so this many stands for
    /// as many agents (the wire bench compares 1 with one per cell).
    #[arg(long, default_value_t = 1)]
    pub sessions: usize,
}

impl LoadArgs {
    /// The cells and the pours they replay (simulated or read now).
    pub fn cells(&self) -> Result<(Vec<CellId>, Vec<Arc<Timeline>>)> {
        self.site.validate()?;
        let ids = numbered_cells(&self.site.site, &self.prefix, self.cells)?;
        let timelines = match &self.from {
            Some(dir) => recorded_timelines(dir, self.pours)?,
            None => simulated_timelines(self.pours, self.seed)?,
        };
        Ok((ids, timelines.into_iter().map(Arc::new).collect()))
    }

    /// `pour-edge load`: publishes until `--seconds` have passed or Ctrl-C,
    /// then prints the counts and the lateness.
    pub async fn execute(self) -> Result<()> {
        let (ids, timelines) = self.cells()?;
        tracing::info!(cells = self.cells, pours = timelines.len(), "replaying");
        anyhow::ensure!(self.sessions >= 1, "--sessions must be at least 1");
        let mut sessions = Vec::with_capacity(self.sessions);
        for _ in 0..self.sessions.min(self.cells.max(1)) {
            sessions.push(pour_zenoh::open(&self.site.zenoh).await?);
        }
        let (truth, duration) = (self.truth, self.seconds.map(Duration::from_secs_f64));
        let ramp = Duration::from_secs_f64(self.ramp_s.max(0.0));
        let report = shutdown::on_thread("load", move |stop| {
            run(&sessions, &ids, &timelines, truth, duration, ramp, stop)
        })
        .await?;
        println!(
            "published {} messages in {:.1} s ({} failed); lateness p50 {:.2} ms, p99 {:.2} ms",
            report.messages,
            report.seconds,
            report.failed,
            report.lateness_p50_ms,
            report.lateness_p99_ms
        );
        Ok(())
    }
}

/// `n` held-out simulated pours (containers 1-3), recorded in memory and read
/// back, so they replay exactly as a dataset file would.
pub fn simulated_timelines(n: usize, seed: u64) -> Result<Vec<Timeline>> {
    let specs = dataset::recipe("heldout", seed, None)?;
    specs
        .iter()
        .take(n.max(1))
        .map(|spec| {
            let mut writer = PourWriter::new(Cursor::new(Vec::new()))?;
            record_pour(spec, &mut writer)?;
            let bytes = writer.finish()?.into_inner();
            let rec = Recording::from_bytes(&bytes, "simulated pour")?;
            let cell = rec
                .cells
                .into_values()
                .next()
                .context("the simulated recording holds no cell")?;
            let cell = PourRecording {
                metadata: rec.metadata.clone(),
                ..cell
            };
            Ok(Timeline::from_recording(&cell)?)
        })
        .collect()
}

/// The pours of a directory of single-cell `.mcap` files.
pub fn recorded_timelines(dir: &Path, limit: usize) -> Result<Vec<Timeline>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    anyhow::ensure!(!files.is_empty(), "no .mcap files in {}", dir.display());
    files
        .iter()
        .take(limit.max(1))
        .map(|p| {
            let rec = PourRecording::read(p)?;
            Timeline::from_recording(&rec).with_context(|| p.display().to_string())
        })
        .collect()
}

const LATENESS_WINDOW: usize = 1 << 18;

/// What one run published.
#[derive(Debug, Clone, Default)]
pub struct LoadReport {
    pub messages: u64,
    pub failed: u64,
    pub seconds: f64,
    /// How late messages went out after they were due, ms.
    pub lateness_p50_ms: f64,
    pub lateness_p99_ms: f64,
}

struct CellOut {
    player: Player,
    /// Declared with the cell's liveliness token before its first message.
    publishers: Option<StreamPublishers>,
}

/// The cell's publishers, declared (with its liveliness token, kept in
/// `tokens`) on first use.
fn publishers<'a>(
    out: &'a mut CellOut,
    session: &Session,
    cell: &CellId,
    tokens: &mut Vec<pour_zenoh::zenoh::liveliness::LivelinessToken>,
) -> Result<&'a StreamPublishers> {
    if out.publishers.is_none() {
        out.publishers = Some(StreamPublishers::declare(session, cell)?);
        tokens.push(
            session
                .liveliness()
                .declare_token(cell.liveliness("load")?)
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring a liveliness token: {e}"))?,
        );
    }
    out.publishers.as_ref().context("declared just now")
}

fn percentile(sorted: &[i64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64 / 1e6
}

/// Publishes `cells`, cell `i` playing `timelines[i % len]` from
/// `sessions[i % len]`, until `stop` is set or `duration` has passed.
/// Blocking: give it its own thread
/// ([`crate::shutdown::on_thread`]).
/// Each cell answers its `info` queryable and holds a liveliness token.
/// The cells enter their pours at spread-out points, so they do not pour in
/// lockstep; cell `i` starts `ramp * i / cells` after the first.
#[allow(clippy::too_many_arguments)]
pub fn run(
    sessions: &[Session],
    cells: &[CellId],
    timelines: &[Arc<Timeline>],
    with_truth: bool,
    duration: Option<Duration>,
    ramp: Duration,
    stop: &AtomicBool,
) -> Result<LoadReport> {
    let ramp_ns = i64::try_from(ramp.as_nanos()).unwrap_or(i64::MAX);
    play(
        sessions, cells, timelines, with_truth, duration, stop, None, 1.0, ramp_ns,
    )
}

/// As [`run`], every cell from the start of its recording, together (the
/// cells of one recorded site stay in step), once or (`repeat`) lap after
/// lap: `pour-edge replay`. At `speed` above 1 the messages go out that
/// much faster and their timestamps, which keep following the sample
/// counts, run ahead of the clock (for recorders and dashboards; the
/// inference service refuses data more than 10 s ahead).
#[allow(clippy::too_many_arguments)]
pub fn replay(
    session: &Session,
    cells: &[CellId],
    timelines: &[Arc<Timeline>],
    with_truth: bool,
    repeat: bool,
    speed: f64,
    stop: &AtomicBool,
) -> Result<LoadReport> {
    let laps = (!repeat).then_some(1);
    play(
        std::slice::from_ref(session),
        cells,
        timelines,
        with_truth,
        None,
        stop,
        laps,
        speed,
        0,
    )
}

#[allow(clippy::too_many_arguments)]
fn play(
    sessions: &[Session],
    cells: &[CellId],
    timelines: &[Arc<Timeline>],
    with_truth: bool,
    duration: Option<Duration>,
    stop: &AtomicBool,
    // Replay: this many laps, every cell from its start; load: spread out, no end.
    laps: Option<u64>,
    // Stream time per host time.
    speed: f64,
    // Cell `i` starts `ramp_ns * i / cells` after the first.
    ramp_ns: i64,
) -> Result<LoadReport> {
    anyhow::ensure!(!timelines.is_empty(), "no pours to replay");
    let session = sessions.first().context("no session to publish from")?;
    let start = now_ns() + 200_000_000;
    let mut infos = HashMap::new();
    let mut outs = Vec::with_capacity(cells.len());
    let mut tokens = Vec::with_capacity(cells.len());
    for (i, cell) in cells.iter().enumerate() {
        let tl = timelines[i % timelines.len()].clone();
        infos.insert(
            cell.queryable(Queryable::Info),
            encode(&tl.cell_info(cell.site(), cell.cell(), "load")),
        );
        // Spread both the pour position and the hop phase over the cells.
        let phase = if laps.is_none() {
            tl.period_ns() / cells.len().max(1) as i64 * i as i64 + (i as i64 % 16) * 1_000_000
        } else {
            0
        };
        let delay = (ramp_ns as i128 * i as i128 / cells.len().max(1) as i128) as i64;
        let player = Player::new(tl, start + delay, phase);
        outs.push(CellOut {
            player,
            publishers: None,
        });
    }
    let _info = match cells.first() {
        Some(c) => Some(
            session
                .declare_queryable(keys::queryable_of_all_cells(
                    Some(c.site()),
                    Queryable::Info,
                )?)
                .callback(move |query| {
                    if let Some(bytes) = infos.get(query.key_expr().as_str()) {
                        let _ = query.reply(query.key_expr().clone(), bytes.clone()).wait();
                    }
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the info queryable: {e}"))?,
        ),
        None => None,
    };

    let mut heap: BinaryHeap<std::cmp::Reverse<(i64, usize)>> = outs
        .iter()
        .enumerate()
        .map(|(i, o)| std::cmp::Reverse((o.player.next_due_ns(), i)))
        .collect();
    let began = Instant::now();
    let mut report = LoadReport::default();
    // The most recent lateness figures (bounded, so a long run stays small).
    let mut lateness = std::collections::VecDeque::with_capacity(LATENESS_WINDOW);
    let mut next_log = Instant::now() + Duration::from_secs(5);
    let mut logged = 0u64;
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| began.elapsed() < d) {
        let Some(&std::cmp::Reverse((due, i))) = heap.peek() else {
            break;
        };
        // The stream's clock: `speed` times the host's since the start.
        let now = start + ((now_ns() - start) as f64 * speed) as i64;
        if due > now {
            let wait = ((due - now) as f64 / speed) as i64;
            std::thread::sleep(Duration::from_nanos(wait.clamp(0, 50_000_000) as u64));
            continue;
        }
        heap.pop();
        let out = &mut outs[i];
        let msg = out.player.pop();
        if msg.stream() != Stream::Truth || with_truth {
            let from = &sessions[i % sessions.len()];
            match publishers(out, from, &cells[i], &mut tokens)?.put(&msg) {
                Ok(()) => report.messages += 1,
                Err(_) => report.failed += 1,
            }
            if lateness.len() == LATENESS_WINDOW {
                lateness.pop_front();
            }
            lateness.push_back(now - due);
        }
        if laps.is_none_or(|n| out.player.lap() < n) {
            heap.push(std::cmp::Reverse((out.player.next_due_ns(), i)));
        }
        if Instant::now() >= next_log {
            let rate = (report.messages - logged) as f64 / 5.0;
            tracing::info!(cells = cells.len(), "published {rate:.0} messages/s");
            logged = report.messages;
            next_log += Duration::from_secs(5);
        }
    }
    let mut lateness: Vec<i64> = lateness.into();
    lateness.sort_unstable();
    report.seconds = began.elapsed().as_secs_f64();
    report.lateness_p50_ms = percentile(&lateness, 50.0);
    report.lateness_p99_ms = percentile(&lateness, 99.0);
    drop(tokens);
    Ok(report)
}
