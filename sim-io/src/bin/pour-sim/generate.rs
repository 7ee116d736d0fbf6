//! `pour-sim generate`: run a recipe's pours on every core and write them.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use pour_recording::PourWriter;
use pour_sim::dataset::{Custom, PourSpec, RECIPES, recipe};
use pour_sim::params::AcousticRanges;
use pour_sim_io::record::{Recorded, record_pour};

use crate::render::container;

#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// Recipe: train, train-full, heldout, heldout-containers, heldout-liquids,
    /// heldout-heights, heldout-noise, heldout-sources, or custom (with
    /// --pours and --containers). `--recipe list` prints what each holds.
    #[arg(long, default_value = "custom")]
    recipe: String,
    /// Number of pours (custom recipe).
    #[arg(long, default_value_t = 10)]
    pours: usize,
    /// Containers, comma separated: built-ins 1-9 or JSON files (custom recipe).
    #[arg(long, default_value = "1,2,3", value_delimiter = ',')]
    containers: Vec<String>,
    /// Base seed; the same seed and recipe give the same files.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory; pours go to DIR/RECIPE/pour-NNNN.mcap.
    #[arg(long, default_value = "out/dataset")]
    out: PathBuf,
    /// Worker threads (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Acoustic randomisation: original (docs/sim.md, what the committed
    /// models learnt) or widened (to cover real recordings,
    /// docs/results/sim-vs-real.md); widened pours go to DIR/RECIPE-widened/.
    #[arg(long, default_value = "original")]
    acoustics: AcousticRanges,
}

fn write_pour(spec: &PourSpec, path: &Path) -> Result<Recorded> {
    let mut writer = PourWriter::create(path)?;
    let recorded = record_pour(spec, &mut writer)?;
    writer.finish()?;
    Ok(recorded)
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    if a.recipe == "list" {
        for (name, what) in RECIPES {
            println!("{name:20} {what}");
        }
        println!(
            "{:20} --pours N into --containers (default 10 into 1,2,3)",
            "custom"
        );
        return Ok(());
    }
    let custom = Custom {
        pours: a.pours,
        containers: a
            .containers
            .iter()
            .map(|c| container(c))
            .collect::<Result<_>>()?,
    };
    let mut pours = recipe(&a.recipe, a.seed, Some(&custom))?;
    if pours.is_empty() {
        bail!("recipe {} has no pours", a.recipe);
    }
    pours
        .iter_mut()
        .for_each(|p| p.scenario.acoustics = a.acoustics);
    let dir = match a.acoustics {
        AcousticRanges::Original => a.out.join(&a.recipe),
        widened => a.out.join(format!("{}-{}", a.recipe, widened.name())),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .max(1);
    let bar = ProgressBar::new(pours.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} pours, eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Result<Recorded>)>> = Mutex::new(Vec::new());
    let started = Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = pours.get(i) else { break };
                    let path = dir.join(format!("pour-{:04}.mcap", spec.index));
                    let res =
                        write_pour(spec, &path).with_context(|| format!("pour {}", path.display()));
                    results
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push((i, res));
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results.sort_by_key(|r| r.0);
    let mut simulated = 0.0;
    let mut failed = 0;
    for (_, r) in &results {
        match r {
            Ok(w) => simulated += w.seconds,
            Err(e) => {
                failed += 1;
                eprintln!("error: {e:#}");
            }
        }
    }
    let volumes: Vec<f64> = results
        .iter()
        .filter_map(|r| r.1.as_ref().ok().map(|w| w.volume_ml))
        .collect();
    println!(
        "{} pours ({} failed) of {:.0} simulated s in {:.1} s wall on {jobs} threads: {:.0}x real time; mean final volume {:.0} ml; files in {}",
        results.len(),
        failed,
        simulated,
        wall,
        simulated / wall.max(1e-9),
        volumes.iter().sum::<f64>() / volumes.len().max(1) as f64,
        dir.display()
    );
    if failed > 0 {
        bail!("{failed} pours failed");
    }
    Ok(())
}
