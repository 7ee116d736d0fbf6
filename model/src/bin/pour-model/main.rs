//! `pour-model`: train, evaluate and export pouring models.

mod track;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use pour_features::contract::{ModelInfo, ModelKind};
use pour_model::augment::{NoiseBank, SnrMode};
use pour_model::data::{Pour, list_pours, load_pour};
use pour_model::eval;
use pour_model::net::Warmup;
use pour_model::train::{self, Progress, TrainConfig};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "MP-Net and baselines: train on pour datasets, evaluate, export"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train a model on a directory of pour .mcap files.
    Train(TrainArgs),
    /// Evaluate a model on a directory of pours: fraction of frames within
    /// 1..10 mm, in 4 s windows and statefully over whole pours.
    Eval(EvalArgs),
    /// Export a trained model to ONNX (docs/model-contract.md) and check it.
    Export(ExportArgs),
    /// Reproduce the paper's Fig. 7 (tables and PNG charts) from trained models.
    Figures(FiguresArgs),
    /// Track a recorded pour (WAV, optional F/T CSV, or MCAP) with the
    /// served estimator: the air column per model frame as CSV.
    Track(track::TrackArgs),
}

#[derive(clap::Args, Debug)]
struct FiguresArgs {
    /// Directory with mpnet, apnet, ftnet, mpnet-star, apnet-star, mpnet-wide,
    /// apnet-wide, mpnet-low and apnet-low `.safetensors` (+ `.json`).
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Held-out pours into containers 1-3 (`pour-sim generate --recipe heldout`).
    #[arg(long)]
    heldout: PathBuf,
    /// Pours into containers 4-9 (`pour-sim generate --recipe heldout-containers`).
    #[arg(long)]
    containers: Option<PathBuf>,
    /// Where fig7.md, fig7a.png and fig7b.png go.
    #[arg(long, default_value = "docs/results")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// Weights written by `train`.
    #[arg(long)]
    model: PathBuf,
    /// ONNX file to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Directory of training pours (e.g. from `pour-sim generate --recipe train`).
    #[arg(long)]
    data: PathBuf,
    /// mpnet, apnet or ftnet.
    #[arg(long, default_value = "mpnet")]
    kind: String,
    /// Noise augmentation: `paper` (0-20 dB and clean, as MP-Net), `wide`
    /// (-20..20 dB and clean), `low` (-20..-5 dB, Fig. 7 b below 0 dB) or
    /// `clean` (none: MP-Net*, AP-Net*).
    #[arg(long, default_value = "paper")]
    noise: String,
    /// Probability that a clip loses its audio or its F/T.
    #[arg(long, default_value_t = 0.0)]
    modality_dropout: f64,
    /// Share of clips that start where the air column is at least 120 mm
    /// (only the tallest container has such columns); 0 draws starts evenly.
    #[arg(long, default_value_t = 0.0)]
    long_column_share: f64,
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    #[arg(long, default_value_t = 32)]
    batch: usize,
    #[arg(long, default_value_t = 2e-3)]
    lr: f64,
    /// Every this many batches is one of long clips (0: never), so a model
    /// run statefully over a whole pour stays accurate.
    #[arg(long, default_value_t = 4)]
    long_every: usize,
    /// Long clips are this many times 4 s (in as many times fewer clips).
    #[arg(long, default_value_t = 4)]
    long_factor: usize,
    /// The cosine decay of the learning rate ends at this fraction of --lr.
    #[arg(long, default_value_t = 0.1)]
    lr_floor: f64,
    /// Return an exponential moving average of the weights with this decay
    /// per step (e.g. 0.999), not the last weights; 0 turns it off.
    /// Checkpoints hold the last weights.
    #[arg(long, default_value_t = 0.0)]
    ema: f64,
    /// Weight of the squared errors in each clip's first --warmup-frames
    /// frames against 1 for the rest (1: the paper's plain MSE): a causal
    /// network starting from a zero state is weakest there.
    #[arg(long, default_value_t = 1.0)]
    warmup_weight: f64,
    /// Frames (16 ms each) that --warmup-weight covers.
    #[arg(long, default_value_t = 63)]
    warmup_frames: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Save the weights so far to --out every this many steps (0: only at the end).
    #[arg(long, default_value_t = 500)]
    checkpoint_every: usize,
    /// Keep every checkpoint as OUT-stepN.safetensors (for learning curves)
    /// instead of overwriting --out.
    #[arg(long)]
    keep_checkpoints: bool,
    /// Weights file to write (`.safetensors`; the model info goes next to it as `.json`).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// Weights written by `train`.
    #[arg(long)]
    model: PathBuf,
    /// Directory of evaluation pours.
    #[arg(long)]
    data: PathBuf,
    /// Mix noise in at this SNR (dB); clean if absent.
    #[arg(long)]
    snr: Option<f64>,
    /// Only this kind of noise (ego, pr2, babble or music); all four if absent.
    #[arg(long)]
    noise_kind: Option<String>,
}

fn load_all(dir: &Path) -> Result<Vec<Pour>> {
    let files = list_pours(dir)?;
    let bar =
        ProgressBar::new(files.len() as u64).with_message(format!("loading {}", dir.display()));
    bar.set_style(
        ProgressStyle::with_template("{msg} {bar:30} {pos}/{len}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let pours = files
        .iter()
        .map(|f| {
            bar.inc(1);
            load_pour(f)
        })
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish_and_clear();
    Ok(pours)
}

struct Bar {
    bar: ProgressBar,
    ema: Option<f32>,
    started: Instant,
    /// Where checkpoints go (the output file, overwritten as training goes).
    checkpoint: PathBuf,
    /// Each checkpoint to its own file, named after its step.
    keep: bool,
}

/// `dir/name.safetensors` -> `dir/name-step{step}.safetensors`.
fn step_path(path: &Path, step: usize) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    path.with_file_name(format!("{stem}-step{step}.safetensors"))
}

impl Progress for Bar {
    fn step(&mut self, step: usize, loss: f32) {
        let ema = self.ema.map_or(loss, |e| 0.98 * e + 0.02 * loss);
        self.ema = Some(ema);
        let msg = format!("loss {ema:.5} (rms {:.1} mm)", ema.max(0.0).sqrt() * 150.0);
        // Without a terminal the bar draws nothing: log a line now and then instead.
        if !std::io::stderr().is_terminal() && step.is_multiple_of(100) {
            eprintln!(
                "step {step}: {msg}, {:.0} s",
                self.started.elapsed().as_secs_f64()
            );
        }
        self.bar.set_message(msg);
        self.bar.inc(1);
    }

    fn checkpoint(&mut self, step: usize, weights: &candle_nn::VarMap, info: &ModelInfo) {
        let path = if self.keep {
            step_path(&self.checkpoint, step)
        } else {
            self.checkpoint.clone()
        };
        let line = match train::save_weights(weights, info, &path) {
            Ok(()) => format!("checkpoint at step {step}: {}", path.display()),
            Err(e) => format!("checkpoint at step {step} failed: {e:#}"),
        };
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }
}

fn train_cmd(a: TrainArgs) -> Result<()> {
    let kind = ModelKind::parse(&a.kind)
        .with_context(|| format!("unknown kind {:?}; use mpnet, apnet or ftnet", a.kind))?;
    let pours = load_all(&a.data)?;
    let mut cfg = TrainConfig::new(kind);
    cfg.steps = a.steps;
    cfg.batch = a.batch;
    cfg.learning_rate = a.lr;
    anyhow::ensure!(
        (0.0..=1.0).contains(&a.lr_floor),
        "--lr-floor {} is not a fraction in 0..=1",
        a.lr_floor
    );
    anyhow::ensure!(
        (0.0..1.0).contains(&a.ema),
        "--ema {} is not a decay in 0..1",
        a.ema
    );
    cfg.lr_floor = a.lr_floor;
    anyhow::ensure!(a.long_factor >= 1, "--long-factor must be at least 1");
    cfg.long_every = a.long_every;
    cfg.long_factor = a.long_factor;
    cfg.ema_decay = a.ema;
    cfg.seed = a.seed;
    cfg.modality_dropout = a.modality_dropout;
    anyhow::ensure!(
        (0.0..=1.0).contains(&a.long_column_share),
        "--long-column-share {} is not a fraction in 0..=1",
        a.long_column_share
    );
    cfg.long_column_share = a.long_column_share;
    anyhow::ensure!(
        a.warmup_weight.is_finite() && a.warmup_weight > 0.0,
        "--warmup-weight {} is not a positive weight",
        a.warmup_weight
    );
    cfg.warmup = Warmup {
        frames: a.warmup_frames,
        weight: a.warmup_weight,
    };
    cfg.checkpoint_every = a.checkpoint_every;
    let (noise_label, snr) = match a.noise.as_str() {
        "paper" => ("noise 0-20 dB mixed", SnrMode::paper_mixed()),
        "wide" => ("noise -20..20 dB mixed", SnrMode::wide()),
        "low" => ("noise -20..-5 dB mixed", SnrMode::low()),
        "clean" => ("clean", SnrMode::Clean),
        other => anyhow::bail!("unknown --noise {other:?}; use paper, wide, low or clean"),
    };
    cfg.snr = snr;
    let norm = train::measure_normalization(&pours);
    let mut recipe = format!(
        "{} pours of {}, training seed {}, {} steps of {}, {}",
        pours.len(),
        pour_model::data::dataset_name(&pours, &a.data),
        a.seed,
        a.steps,
        a.batch,
        noise_label
    );
    if a.lr_floor != 0.1 {
        recipe += &format!(", lr {} cosine to {} of it", a.lr, a.lr_floor);
    }
    if (a.long_every, a.long_factor) != (4, 4) {
        recipe += &format!(
            ", every {}th batch of {} s clips",
            a.long_every,
            4 * a.long_factor
        );
    }
    if a.long_column_share > 0.0 {
        recipe += &format!(
            ", {} of clips starting at >= {} mm of air",
            a.long_column_share,
            train::LONG_COLUMN_MM
        );
    }
    if a.warmup_weight != 1.0 {
        recipe += &format!(
            ", errors of the first {} frames weighted {}",
            a.warmup_frames, a.warmup_weight
        );
    }
    if a.ema > 0.0 {
        recipe += &format!(", weights averaged (EMA {})", a.ema);
    }
    let bar = ProgressBar::new(a.steps as u64);
    bar.set_style(
        ProgressStyle::with_template("[{elapsed_precise}] {bar:40} {pos}/{len} {msg} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let started = Instant::now();
    let trained = train::train(
        &pours,
        &cfg,
        norm,
        &recipe,
        &mut Bar {
            bar: bar.clone(),
            ema: None,
            started,
            checkpoint: a.out.clone(),
            keep: a.keep_checkpoints,
        },
    )?;
    bar.finish_and_clear();
    train::save(&trained, &a.out)?;
    println!(
        "trained {} ({} steps) in {:.1} min; wrote {}",
        kind.name(),
        a.steps,
        started.elapsed().as_secs_f64() / 60.0,
        a.out.display()
    );
    Ok(())
}

fn eval_cmd(a: EvalArgs) -> Result<()> {
    let model = train::load(&a.model)?;
    let pours = load_all(&a.data)?;
    let mut bank = NoiseBank::new(30.0, 99);
    if let Some(kind) = &a.noise_kind {
        bank = bank.only(kind).with_context(|| {
            format!("unknown --noise-kind {kind:?}; use ego, pr2, babble or music")
        })?;
    }
    let noise = a.snr.map(|s| (&bank, s));
    let w = eval::windows(&model, &pours, 251, noise)?;
    let s = eval::stateful(&model, &pours, noise)?;
    println!("| threshold mm | 4 s windows | whole pours |");
    println!("|---|---|---|");
    for e in [1.0, 2.0, 3.0, 5.0, 8.0, 10.0] {
        println!(
            "| {e} | {:.1} % | {:.1} % |",
            100.0 * w.within(e),
            100.0 * s.within(e)
        );
    }
    println!(
        "mean |error|: windows {:.2} mm, whole pours {:.2} mm",
        w.mean(),
        s.mean()
    );
    let ((wl, wh), (sl, sh)) = (w.within_interval(5.0), s.within_interval(5.0));
    println!(
        "within 5 mm, 95 % interval over pours (bootstrap): windows {:.1}-{:.1} %, whole pours {:.1}-{:.1} %",
        100.0 * wl,
        100.0 * wh,
        100.0 * sl,
        100.0 * sh
    );
    println!(
        "\nwithin 5 mm by true air column:\n| H_a mm | frames | windows | whole pours | bias whole pours mm |\n|---|---|---|---|---|"
    );
    for lo in (0..150).step_by(30) {
        let band = |e: &eval::Errors| e.filter(|h, _| h >= lo as f32 && h < (lo + 30) as f32);
        let (bw, bs) = (band(&w), band(&s));
        println!(
            "| {lo}-{} | {} | {:.1} % | {:.1} % | {:+.2} |",
            lo + 30,
            bw.abs_mm.len(),
            100.0 * bw.within(5.0),
            100.0 * bs.within(5.0),
            bs.bias()
        );
    }
    // Only container 3 holds air columns over 120 mm, so a band's figure is
    // partly a container's.
    let mut containers: Vec<&str> = pours.iter().map(|p| p.container_id()).collect();
    containers.sort_unstable();
    containers.dedup();
    println!(
        "\nwithin 5 mm by target container:\n| container | pours | windows | whole pours | mean |error| windows mm | bias whole pours mm |\n|---|---|---|---|---|---|"
    );
    for id in containers {
        let of = |e: &eval::Errors| e.of_pours(|i| pours[i].container_id() == id);
        let (cw, cs) = (of(&w), of(&s));
        let count = pours.iter().filter(|p| p.container_id() == id).count();
        println!(
            "| {id} | {count} | {:.1} % | {:.1} % | {:.2} | {:+.2} |",
            100.0 * cw.within(5.0),
            100.0 * cs.within(5.0),
            cw.mean(),
            cs.bias()
        );
    }
    // The target's fill before the pour: MP-Net's F/T tells how long the
    // bottle has poured, which gives the air column only from an empty start.
    let empty: Vec<bool> = pours
        .iter()
        .map(|p| p.metadata.as_ref().is_none_or(|m| m.initial_fill_mm <= 0.0))
        .collect();
    println!(
        "\nwithin 5 mm by the target's fill before the pour:\n| start | pours | windows | whole pours |\n|---|---|---|---|"
    );
    for (label, want) in [("empty", true), ("part-filled", false)] {
        let count = empty.iter().filter(|e| **e == want).count();
        if count == 0 {
            continue;
        }
        let pick = |e: &eval::Errors| e.of_pours(|i| empty[i] == want).within(5.0);
        println!(
            "| {label} | {count} | {:.1} % | {:.1} % |",
            100.0 * pick(&w),
            100.0 * pick(&s)
        );
    }
    println!(
        "\nwithin 5 mm by time since the zero state (4 s windows):\n| s | windows |\n|---|---|"
    );
    for (lo, hi) in [(0, 16), (16, 31), (31, 63), (63, 125), (125, 251)] {
        let part = w.filter(|_, p| p >= lo && p < hi);
        println!(
            "| {:.2}-{:.2} | {:.1} % |",
            f64::from(lo) * 0.016,
            f64::from(hi) * 0.016,
            100.0 * part.within(5.0)
        );
    }
    // The paper counts "input sequences"; a causal network's answer for a
    // 4 s sequence is its last frame, the one the paper's control rule uses.
    println!(
        "last frame of each 4 s window (the paper's input sequences): {:.1} % within 5 mm",
        100.0 * w.filter(|_, p| p == 250).within(5.0)
    );
    Ok(())
}

fn export_cmd(a: ExportArgs) -> Result<()> {
    let model = train::load(&a.model)?;
    let bytes = pour_model::export::to_onnx_bytes(&model.net, &model.info)?;
    let info = pour_features::onnx::check_model(&bytes)
        .context("the exported model breaks the contract")?;
    std::fs::write(&a.out, &bytes).with_context(|| format!("writing {}", a.out.display()))?;
    println!(
        "wrote {} ({} kB, {}, {} layers of {})",
        a.out.display(),
        bytes.len() / 1024,
        info.kind.name(),
        info.layers,
        info.hidden
    );
    Ok(())
}

fn figures_cmd(a: FiguresArgs) -> Result<()> {
    let heldout = load_all(&a.heldout)?;
    let containers = match &a.containers {
        Some(dir) => load_all(dir)?,
        None => Vec::new(),
    };
    let started = Instant::now();
    let results = pour_model::figures::evaluate(&a.models, &heldout, &containers, &mut |what| {
        eprintln!("[{:>4.0} s] {what}", started.elapsed().as_secs_f64())
    })?;
    // The program by name, not by where this machine's target directory is.
    let command = std::iter::once("pour-model".to_owned())
        .chain(std::env::args().skip(1))
        .collect::<Vec<_>>()
        .join(" ");
    pour_model::figures::write(&results, &a.out, &command)?;
    for (text, ok) in pour_model::figures::checks(&results) {
        println!("{} {text}", if ok { "PASS" } else { "FAIL" });
    }
    println!("wrote {}/fig7.md, fig7a.png, fig7b.png", a.out.display());
    Ok(())
}

/// Candle's own thread pool spins between its small ops and took a fifth of
/// the CPU from the LSTM shard threads and the batch sampler on two cores
/// (120 steps: 32-34 s with two threads, 27-29 s with one); an explicit
/// `CANDLE_NUM_THREADS` still wins.
fn single_threaded_candle() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: called first thing in `main`, before any other thread exists.
        #[allow(unsafe_code)]
        unsafe {
            std::env::set_var("CANDLE_NUM_THREADS", "1");
        }
    }
}

fn main() -> Result<()> {
    single_threaded_candle();
    match Cli::parse().command {
        Command::Train(a) => train_cmd(a),
        Command::Eval(a) => eval_cmd(a),
        Command::Export(a) => export_cmd(a),
        Command::Figures(a) => figures_cmd(a),
        Command::Track(a) => track::track_cmd(a),
    }
}
