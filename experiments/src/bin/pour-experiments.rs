//! `pour-experiments`: the paper's robot experiments in simulation.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use pour_experiments::studies::{self, Study};
use pour_experiments::study::{self, ModelRef};
use pour_experiments::suite::{self, RunInfo};
use pour_experiments::sweep::{self, Sweep};
use pour_experiments::trial::{self, Condition, Senses, Trial};
use pour_inference::height::HeightConfig;
use pour_sim::params::AcousticRanges;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Closed-loop pouring experiments in simulation, faster than real time",
    long_about = "Runs the paper's robot experiments (containers, pouring heights, source \
                  containers, noise levels x targets, loudspeaker positions, initial liquid \
                  heights, liquids, noise types) and shape prediction in simulation, closed \
                  loop through the inference engine and the ONNX models, and writes a \
                  Markdown report with PNG figures.\n\n\
                  Example: pour-experiments --trials 5 run          (all studies)\n         \
                  pour-experiments --trials 2 run containers shape"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Trials per condition (the paper: 5).
    #[arg(long, global = true, default_value_t = 5)]
    trials: usize,
    /// Models to compare, name=path.onnx[@study+study...] (only in those
    /// studies); the first is the one the targets and the shape study are about.
    #[arg(
        long,
        global = true,
        value_delimiter = ',',
        default_value = "MP-Net=models/mpnet.onnx,AP-Net=models/apnet.onnx,AP-Net*=models/apnet-star.onnx@noise-levels"
    )]
    models: Vec<String>,
    /// Worker threads (default: the machine's cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// The report; its figures go into a directory named after it.
    #[arg(long, global = true, default_value = "docs/results/experiments.md")]
    out: PathBuf,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Runs studies (all when none is named) and writes the report.
    Run {
        /// containers, heights, sources, noise-levels, speakers,
        /// initial-fill, liquids, noise-kinds, shape.
        studies: Vec<String>,
    },
    /// Lists the studies and their conditions.
    List,
    /// A validation sweep with the first model: pours over containers and
    /// targets on seeds no study or test uses; a table per container of the
    /// bias, mean and worst |error| on stdout. Choose settings here.
    Sweep {
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        containers: Vec<usize>,
        #[arg(long, value_delimiter = ',', default_value = "30,40,60")]
        targets: Vec<f32>,
        /// Instead of --targets, one target per container at this share of
        /// its height (0.1: the shape study's pours, to check profiles on).
        #[arg(long)]
        target_share: Option<f64>,
        /// Pours per container and target.
        #[arg(long, default_value_t = 10)]
        seeds: usize,
        #[arg(long, default_value = "ego")]
        noise: String,
        #[arg(long, default_value_t = 5.0)]
        snr: f64,
        /// The stop rule's P(H_a <= target) a stopping latency ahead.
        #[arg(long, default_value_t = Condition::default().stop_probability)]
        stop_probability: f32,
        /// Which sensors reach the service: all, ft-dead, sound-only.
        #[arg(long, default_value = "all", value_parser = senses)]
        senses: Senses,
        /// Height-filter settings to try, as JSON over the served defaults
        /// (field names of `pour_inference::height::HeightConfig`), e.g.
        /// '{"model_drift_mm": 6.0}'.
        #[arg(long, default_value = "{}", value_parser = height_config)]
        height: HeightConfig,
        /// The simulator's acoustic randomisation: original, or widened to
        /// cover real recordings (docs/sim.md).
        #[arg(long, default_value = "original")]
        acoustics: AcousticRanges,
    },
    /// One pour with the first model: its course as CSV on stdout
    /// (time, estimate, truth) and as a PNG.
    Trace {
        #[arg(long, default_value_t = 1)]
        container: usize,
        #[arg(long, default_value_t = 60.0)]
        target: f32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "ego")]
        noise: String,
        #[arg(long, default_value_t = 5.0)]
        snr: f64,
        #[arg(long, default_value = "trace.png")]
        png: PathBuf,
        /// Which sensors reach the service: all, ft-dead, sound-only.
        #[arg(long, default_value = "all", value_parser = senses)]
        senses: Senses,
    },
}

fn height_config(s: &str) -> Result<HeightConfig, String> {
    serde_json::from_str(s).map_err(|e| format!("not height-filter settings: {e}"))
}

fn senses(s: &str) -> Result<Senses, String> {
    match s {
        "all" => Ok(Senses::All),
        "ft-dead" => Ok(Senses::FtDead),
        "sound-only" => Ok(Senses::SoundOnly),
        other => Err(format!("{other:?}: one of all, ft-dead, sound-only")),
    }
}

fn models(specs: &[String]) -> Result<Vec<ModelRef>> {
    specs
        .iter()
        .map(|m| {
            let (name, rest) = m
                .split_once('=')
                .with_context(|| format!("--models: {m:?} is not name=path.onnx"))?;
            let (path, only_in) = match rest.split_once('@') {
                Some((path, list)) => (path, list.split('+').map(str::to_owned).collect()),
                None => (rest, Vec::new()),
            };
            anyhow::ensure!(
                std::path::Path::new(path).is_file(),
                "--models: no model file at {path}"
            );
            for study in &only_in {
                anyhow::ensure!(
                    studies::by_id(study).is_some(),
                    "--models: {name} names no study {study:?}"
                );
            }
            Ok(ModelRef {
                name: name.to_owned(),
                path: path.into(),
                only_in,
            })
        })
        .collect()
}

fn threads(asked: Option<usize>) -> usize {
    asked.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn chosen(names: &[String]) -> Result<Vec<Study>> {
    if names.is_empty() {
        return Ok(studies::all());
    }
    names
        .iter()
        .map(|n| {
            studies::by_id(n).with_context(|| {
                let ids: Vec<&str> = studies::all().iter().map(|s| s.id).collect();
                format!("no study {n:?}; there are {}", ids.join(", "))
            })
        })
        .collect()
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .init();
    let cli = Cli::parse();
    let names = match &cli.command {
        Command::List => {
            for s in studies::all() {
                let labels: Vec<&str> = s.conditions.iter().map(|c| c.0.as_str()).collect();
                println!("{:<13} {}: {}", s.id, s.title, labels.join("; "));
            }
            return Ok(());
        }
        Command::Run { studies } => studies,
        Command::Sweep {
            containers,
            targets,
            target_share,
            seeds,
            noise,
            snr,
            stop_probability,
            senses,
            height,
            acoustics,
        } => {
            let sweep = Sweep {
                containers: containers.clone(),
                targets_mm: targets.clone(),
                target_share: *target_share,
                seeds: *seeds,
                noise: noise.clone(),
                snr_db: *snr,
                stop_probability: *stop_probability,
                senses: *senses,
                height: *height,
                acoustics: *acoustics,
            };
            let model = models(&cli.models)?
                .into_iter()
                .next()
                .context("--models: none")?;
            let jobs = sweep::jobs(&sweep, &model.path);
            let bar = ProgressBar::new(jobs.len() as u64);
            let outcomes = study::run_all(jobs, threads(cli.threads), || bar.inc(1));
            bar.finish_and_clear();
            print!("{}", sweep::summary(&outcomes));
            return Ok(());
        }
        Command::Trace {
            container,
            target,
            seed,
            noise,
            snr,
            png,
            senses,
        } => {
            let models = models(&cli.models)?;
            let model = models.first().context("--models: name a model")?;
            let trial = Trial {
                condition: Condition {
                    container: *container,
                    target_h_air_mm: *target,
                    noise: noise.clone(),
                    snr_db: *snr,
                    senses: *senses,
                    ..Condition::default()
                },
                seed: *seed,
            };
            let r = trial::run(&model.path, &trial, true)?;
            println!(
                "t_s,estimate_mm,smoothed_mm,truth_mm,sigma_mm,\
                 weight_model,weight_scale,weight_physics,resonance_hz,scale_air_mm"
            );
            for p in &r.trace {
                let [wm, ws, wp] = p.weights;
                println!(
                    "{:.3},{:.2},{:.2},{:.2},{:.2},{wm:.2},{ws:.2},{wp:.2},{:.1},{:.2}",
                    p.t_s,
                    p.estimate_mm,
                    p.smoothed_mm,
                    p.truth_mm,
                    p.sigma_mm,
                    p.resonance_hz,
                    p.scale_air_mm
                );
            }
            let title = format!("Container {container}, target {target} mm, seed {seed}");
            pour_experiments::report::trace_figure(png, &title, &r)?;
            eprintln!(
                "{:?} at {:.1} s (stop sent at {:.2} s): reached {:.1} mm (target {target}), estimate {:.1} mm",
                r.outcome, r.simulated_s, r.stop_sent_s, r.true_h_air_mm, r.estimated_h_air_mm
            );
            return Ok(());
        }
    };
    let studies = chosen(names)?;
    let models = models(&cli.models)?;
    anyhow::ensure!(!models.is_empty(), "--models: name at least one model");
    anyhow::ensure!(cli.trials > 0, "--trials must be at least 1");
    let jobs: Vec<study::Job> = studies
        .iter()
        .flat_map(|s| study::jobs(s, &models, cli.trials))
        .collect();
    let threads = threads(cli.threads);
    let bar = ProgressBar::new(jobs.len() as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} pours, {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let began = Instant::now();
    let outcomes = study::run_all(jobs, threads, || bar.inc(1));
    bar.finish_and_clear();
    let seconds = began.elapsed().as_secs_f64();
    let command = format!(
        "pour-experiments --trials {} run {}",
        cli.trials,
        names.join(" ")
    );
    let info = RunInfo {
        trials: cli.trials,
        threads,
        seconds,
        command: command.trim_end().to_owned(),
    };
    let stem = cli.out.with_extension("");
    let doc = suite::document(&studies, &outcomes, &models, &info, &stem)?;
    if let Some(dir) = cli.out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&cli.out, &doc).with_context(|| format!("writing {}", cli.out.display()))?;
    for v in suite::verdicts(&studies, &outcomes, &models) {
        eprintln!(
            "{} {}: {}",
            if v.met { "met   " } else { "MISSED" },
            v.target,
            v.measured
        );
    }
    eprintln!(
        "{} pours in {seconds:.0} s on {threads} threads; report {}",
        outcomes.len(),
        cli.out.display()
    );
    Ok(())
}
