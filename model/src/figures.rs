//! The paper's Fig. 7 on held-out simulated pours, as markdown tables and PNG
//! charts: (a) fraction of frames within e = 1..10 mm at SNR 5 for the five
//! models, (b) fraction within 5 mm against SNR, and a per-container report.
//!
//! Protocol for (b), cheaper than the paper's one model per SNR: one MP-Net and
//! one AP-Net trained on the whole range (-20..20 dB in 5 dB steps and clean,
//! [`SnrMode::wide`](crate::augment::SnrMode::wide)), each evaluated at every
//! SNR; FT-Net hears nothing, so it is the same model at every SNR.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

use crate::augment::NoiseBank;
use crate::data::Pour;
use crate::eval::{self, Errors};
use crate::plots::{Chart, Series, line_chart};
use crate::train::{self, Trained};

/// Frames per evaluation window: the paper's 4 s.
pub const WINDOW_FRAMES: usize = 251;
/// The SNR of Fig. 7 (a) and of the per-container report.
pub const SNR_A_DB: f64 = 5.0;
/// The SNRs of Fig. 7 (b).
pub const SNRS_B_DB: [f64; 9] = [-20.0, -15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0];
/// Seed of the evaluation noise bank (training banks use other seeds).
const EVAL_NOISE_SEED: u64 = 99;

/// A model in the figures: file stem under the models directory and label.
#[derive(Debug, Clone, Copy)]
pub struct Entry {
    pub stem: &'static str,
    pub label: &'static str,
}

/// The five models of Fig. 7 (a).
pub const FIG_A: [Entry; 5] = [
    Entry {
        stem: "mpnet",
        label: "MP-Net",
    },
    Entry {
        stem: "apnet",
        label: "AP-Net",
    },
    Entry {
        stem: "ftnet",
        label: "FT-Net",
    },
    Entry {
        stem: "mpnet-star",
        label: "MP-Net*",
    },
    Entry {
        stem: "apnet-star",
        label: "AP-Net*",
    },
];

/// The three models of Fig. 7 (b).
pub const FIG_B: [Entry; 3] = [
    Entry {
        stem: "mpnet-wide",
        label: "MP-Net",
    },
    Entry {
        stem: "apnet-wide",
        label: "AP-Net",
    },
    Entry {
        stem: "ftnet",
        label: "FT-Net",
    },
];

/// Errors of one model at one SNR, windowed and stateful.
#[derive(Debug, Clone, Default)]
pub struct Scores {
    pub windows: Errors,
    pub stateful: Errors,
}

fn score(model: &Trained, pours: &[Pour], bank: &NoiseBank, snr: f64) -> Result<Scores> {
    let noise = Some((bank, snr));
    Ok(Scores {
        windows: eval::windows(model, pours, WINDOW_FRAMES, noise)?,
        stateful: eval::stateful(model, pours, noise)?,
    })
}

/// Everything the report shows.
#[derive(Debug, Clone)]
pub struct Results {
    /// Per Fig. 7 (a) model: its scores at [`SNR_A_DB`].
    pub fig_a: Vec<(Entry, Scores)>,
    /// Per Fig. 7 (b) model: scores at each of [`SNRS_B_DB`].
    pub fig_b: Vec<(Entry, Vec<Scores>)>,
    /// Per container of the second set: (id, pours, MP-Net, AP-Net scores at SNR 5).
    pub containers: Vec<(String, usize, Scores, Scores)>,
    pub heldout_pours: usize,
}

fn load_model(dir: &Path, stem: &str) -> Result<Trained> {
    let path = dir.join(format!("{stem}.safetensors"));
    train::load(&path).with_context(|| {
        format!(
            "model {stem} missing or unreadable in {} (train it first, see docs/results/README.md)",
            dir.display()
        )
    })
}

/// Evaluates every model: `heldout` are pours into the training containers,
/// `other_containers` pours into containers the models never saw.
pub fn evaluate(
    models: &Path,
    heldout: &[Pour],
    other_containers: &[Pour],
    progress: &mut dyn FnMut(&str),
) -> Result<Results> {
    anyhow::ensure!(!heldout.is_empty(), "no held-out pours to evaluate on");
    let bank = NoiseBank::new(30.0, EVAL_NOISE_SEED);
    let mut fig_a = Vec::new();
    for entry in FIG_A {
        progress(&format!("Fig. 7 (a): {}", entry.label));
        let model = load_model(models, entry.stem)?;
        fig_a.push((entry, score(&model, heldout, &bank, SNR_A_DB)?));
    }
    let mut fig_b = Vec::new();
    for entry in FIG_B {
        let model = load_model(models, entry.stem)?;
        let mut per_snr = Vec::new();
        for snr in SNRS_B_DB {
            progress(&format!("Fig. 7 (b): {} at {snr} dB", entry.label));
            per_snr.push(score(&model, heldout, &bank, snr)?);
        }
        fig_b.push((entry, per_snr));
    }
    let mp = load_model(models, "mpnet")?;
    let ap = load_model(models, "apnet")?;
    let mut ids: Vec<String> = other_containers
        .iter()
        .map(|p| p.container_id().to_owned())
        .collect();
    ids.sort();
    ids.dedup();
    let mut containers = Vec::new();
    for id in ids {
        progress(&format!("container {id}"));
        let pours: Vec<Pour> = other_containers
            .iter()
            .filter(|p| p.container_id() == id)
            .cloned()
            .collect();
        let (m, a) = (
            score(&mp, &pours, &bank, SNR_A_DB)?,
            score(&ap, &pours, &bank, SNR_A_DB)?,
        );
        containers.push((id, pours.len(), m, a));
    }
    Ok(Results {
        fig_a,
        fig_b,
        containers,
        heldout_pours: heldout.len(),
    })
}

fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// The acceptance checks, each with whether it holds.
pub fn checks(r: &Results) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    if let Some((_, s)) = r.fig_a.iter().find(|(e, _)| e.stem == "mpnet") {
        let (w, st) = (s.windows.within(5.0), s.stateful.within(5.0));
        out.push((
            format!(
                "MP-Net >= 90 % within 5 mm at SNR 5: {} % in 4 s windows, {} % over whole pours",
                pct(w),
                pct(st)
            ),
            w >= 0.9 && st >= 0.9,
        ));
    }
    let find = |stem: &str| r.fig_b.iter().find(|(e, _)| e.stem == stem);
    if let (Some((_, mp)), Some((_, ap))) = (find("mpnet-wide"), find("apnet-wide")) {
        let gaps: Vec<f64> = mp
            .iter()
            .zip(ap)
            .map(|(m, a)| m.windows.within(5.0) - a.windows.within(5.0))
            .collect();
        let worst = gaps.iter().copied().fold(f64::INFINITY, f64::min);
        out.push((
            format!(
                "MP-Net at or above AP-Net at every SNR: smallest gap {} points",
                pct(worst)
            ),
            worst >= 0.0,
        ));
        let low: Vec<f64> = SNRS_B_DB
            .iter()
            .zip(&gaps)
            .filter(|(s, _)| **s <= -15.0)
            .map(|(_, g)| *g)
            .collect();
        let low_worst = low.iter().copied().fold(f64::INFINITY, f64::min);
        out.push((
            format!(
                "MP-Net >= 20 points above AP-Net at SNR <= -15: smallest gap {} points",
                pct(low_worst)
            ),
            low_worst >= 0.2,
        ));
    }
    out
}

/// The markdown report (tables, checks, chart links).
pub fn markdown(r: &Results, command: &str) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Fig. 7 on held-out simulated pours\n");
    let _ = writeln!(
        md,
        "Made by `{command}`. {} held-out pours into containers 1-3 \
         (`pour-sim generate --recipe heldout`); noise mixed into the waveform before the STFT \
         (ego-noise, PR2-like, babble, music; evaluation seed {EVAL_NOISE_SEED}); frames from \
         the first to the last with flow. \"windows\": consecutive 4 s windows, each from a \
         zero state (as trained); \"whole\": each pour run statefully from its start (as served).\n",
        r.heldout_pours
    );
    let _ = writeln!(md, "## Acceptance checks\n");
    for (text, ok) in checks(r) {
        let _ = writeln!(md, "- [{}] {text}", if ok { "x" } else { " " });
    }
    let _ = writeln!(
        md,
        "\n## (a) Fraction of frames within e mm at SNR {SNR_A_DB} dB\n\n![Fig. 7 (a)](fig7a.png)\n"
    );
    let mut header = String::from("| model |");
    let mut rule = String::from("|---|");
    for e in 1..=10 {
        let _ = write!(header, " {e} mm |");
        rule.push_str("---|");
    }
    let _ = writeln!(md, "{header} mean mm |\n{rule}---|");
    for (entry, s) in &r.fig_a {
        for (name, errs) in [("windows", &s.windows), ("whole", &s.stateful)] {
            let _ = write!(md, "| {} ({name}) |", entry.label);
            for e in 1..=10 {
                let _ = write!(md, " {} |", pct(errs.within(e as f32)));
            }
            let _ = writeln!(md, " {:.2} |", errs.mean());
        }
    }
    let _ = writeln!(
        md,
        "\n## (b) Fraction of frames within 5 mm against SNR\n\n\
         One MP-Net and one AP-Net trained on -20..20 dB (5 dB steps) and clean, evaluated at \
         each SNR (the paper trains one model per SNR); FT-Net does not hear.\n\n\
         ![Fig. 7 (b)](fig7b.png)\n"
    );
    let mut header = String::from("| model |");
    let mut rule = String::from("|---|");
    for s in SNRS_B_DB {
        let _ = write!(header, " {s} dB |");
        rule.push_str("---|");
    }
    let _ = writeln!(md, "{header}\n{rule}");
    for (entry, per_snr) in &r.fig_b {
        for (name, pick) in [("windows", 0), ("whole", 1)] {
            let _ = write!(md, "| {} ({name}) |", entry.label);
            for s in per_snr {
                let errs = if pick == 0 { &s.windows } else { &s.stateful };
                let _ = write!(md, " {} |", pct(errs.within(5.0)));
            }
            md.push('\n');
        }
    }
    if !r.containers.is_empty() {
        let _ = writeln!(
            md,
            "\n## Containers the models never saw (SNR {SNR_A_DB} dB, within 5 mm)\n\n\
             `pour-sim generate --recipe heldout-containers`.\n\n\
             | container | pours | MP-Net windows | MP-Net whole | MP-Net mean mm | AP-Net windows | AP-Net whole |\n\
             |---|---|---|---|---|---|---|"
        );
        for (id, n, m, a) in &r.containers {
            let _ = writeln!(
                md,
                "| {id} | {n} | {} | {} | {:.2} | {} | {} |",
                pct(m.windows.within(5.0)),
                pct(m.stateful.within(5.0)),
                m.windows.mean(),
                pct(a.windows.within(5.0)),
                pct(a.stateful.within(5.0)),
            );
        }
    }
    md
}

/// Writes `fig7.md`, `fig7a.png` and `fig7b.png` into `out`.
pub fn write(r: &Results, out: &Path, command: &str) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let fig_a: Vec<Series> = r
        .fig_a
        .iter()
        .map(|(e, s)| Series {
            label: e.label.to_owned(),
            points: (1..=10)
                .map(|t| (f64::from(t), 100.0 * s.windows.within(t as f32)))
                .collect(),
            emphasised: e.stem == "mpnet",
        })
        .collect();
    line_chart(
        &out.join("fig7a.png"),
        &Chart {
            title: "Fig. 7 (a): frames within e mm, SNR 5 dB, 4 s windows",
            x_label: "threshold e (mm)",
            y_label: "frames within e (%)",
            x: (1.0, 10.0),
            y: (0.0, 100.0),
        },
        &fig_a,
    )?;
    let fig_b: Vec<Series> = r
        .fig_b
        .iter()
        .map(|(e, per_snr)| Series {
            label: e.label.to_owned(),
            points: SNRS_B_DB
                .iter()
                .zip(per_snr)
                .map(|(snr, s)| (*snr, 100.0 * s.windows.within(5.0)))
                .collect(),
            emphasised: e.stem == "mpnet-wide",
        })
        .collect();
    line_chart(
        &out.join("fig7b.png"),
        &Chart {
            title: "Fig. 7 (b): frames within 5 mm against SNR, 4 s windows",
            x_label: "SNR (dB)",
            y_label: "frames within 5 mm (%)",
            x: (-20.0, 20.0),
            y: (0.0, 100.0),
        },
        &fig_b,
    )?;
    let path = out.join("fig7.md");
    std::fs::write(&path, markdown(r, command))
        .with_context(|| format!("writing {}", path.display()))
}
