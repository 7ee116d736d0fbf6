//! The paper's Fig. 7 on held-out simulated pours, as markdown tables and PNG
//! charts: (a) fraction of frames within e = 1..10 mm at SNR 5 for the five
//! models, (b) fraction within 5 mm against SNR, and a per-container report.
//!
//! Protocol for (b), cheaper than the paper's one model per SNR: two models
//! per modality, each answering the band of SNRs it was trained for. From
//! 0 dB up the models of (a) (trained on 0..20 dB and clean), below 0 dB one
//! MP-Net and one AP-Net trained on the whole range (-20..20 dB in 5 dB steps
//! and clean, [`SnrMode::wide`](crate::augment::SnrMode::wide)). The wide
//! models are also reported at every SNR (one model for all). FT-Net hears
//! nothing, so it is one model, scored once, at every SNR.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

use crate::augment::NoiseBank;
use crate::data::Pour;
use crate::eval::{self, Errors};
use crate::plots::{Chart, Series, line_chart};
use crate::train::{self, Trained};
use pour_features::contract::ModelKind;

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

/// A modality of Fig. 7 (b) under the banded protocol: the model trained on
/// 0..20 dB answers from [`BAND_SPLIT_DB`] up, the wide one below.
#[derive(Debug, Clone, Copy)]
pub struct Banded {
    pub label: &'static str,
    pub wide: &'static str,
    pub paper: &'static str,
}

/// The lowest SNR answered by the models trained on 0..20 dB.
pub const BAND_SPLIT_DB: f64 = 0.0;

/// The three modalities of Fig. 7 (b).
pub const FIG_B_BANDED: [Banded; 3] = [
    Banded {
        label: "MP-Net",
        wide: "mpnet-wide",
        paper: "mpnet",
    },
    Banded {
        label: "AP-Net",
        wide: "apnet-wide",
        paper: "apnet",
    },
    Banded {
        label: "FT-Net",
        wide: "ftnet",
        paper: "ftnet",
    },
];

impl Banded {
    /// The model stem that answers at `snr_db`.
    pub fn stem_at(&self, snr_db: f64) -> &'static str {
        if snr_db >= BAND_SPLIT_DB {
            self.paper
        } else {
            self.wide
        }
    }
}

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
    /// Per model of [`FIG_B`]: scores at each of [`SNRS_B_DB`].
    pub fig_b: Vec<(Entry, Vec<Scores>)>,
    /// Per modality of Fig. 7 (b), banded protocol: scores at each of [`SNRS_B_DB`].
    pub fig_b_banded: Vec<(Banded, Vec<Scores>)>,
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
        // A model that does not hear scores the same under any noise.
        let deaf = model.info.kind == ModelKind::FtNet;
        let mut per_snr: Vec<Scores> = Vec::new();
        for snr in SNRS_B_DB {
            let scores = match per_snr.first() {
                Some(first) if deaf => first.clone(),
                _ => {
                    progress(&format!("Fig. 7 (b): {} at {snr} dB", entry.stem));
                    score(&model, heldout, &bank, snr)?
                }
            };
            per_snr.push(scores);
        }
        fig_b.push((entry, per_snr));
    }
    let mut fig_b_banded = Vec::new();
    for banded in FIG_B_BANDED {
        // Loaded when nothing above scored it, once per run of SNRs.
        let mut loaded: Option<(&str, Trained)> = None;
        let mut per_snr = Vec::new();
        for (i, snr) in SNRS_B_DB.into_iter().enumerate() {
            let stem = banded.stem_at(snr);
            // Reuse what (a) and the rows of FIG_B already scored.
            let known = fig_b
                .iter()
                .find(|(e, _)| e.stem == stem)
                .map(|(_, s)| &s[i])
                .or_else(|| {
                    fig_a
                        .iter()
                        .find(|(e, _)| e.stem == stem && snr == SNR_A_DB)
                        .map(|(_, s)| s)
                });
            let scores = match known {
                Some(s) => s.clone(),
                None => {
                    progress(&format!("Fig. 7 (b): {stem} at {snr} dB"));
                    let model = match loaded.take() {
                        Some((s, m)) if s == stem => m,
                        _ => load_model(models, stem)?,
                    };
                    let s = score(&model, heldout, &bank, snr)?;
                    loaded = Some((stem, model));
                    s
                }
            };
            per_snr.push(scores);
        }
        fig_b_banded.push((banded, per_snr));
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
        fig_b_banded,
        containers,
        heldout_pours: heldout.len(),
    })
}

fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// MP-Net's share within 5 mm minus AP-Net's, per SNR, in 4 s windows.
fn window_gaps(mp: &[Scores], ap: &[Scores]) -> Vec<f64> {
    mp.iter()
        .zip(ap)
        .map(|(m, a)| m.windows.within(5.0) - a.windows.within(5.0))
        .collect()
}

/// The acceptance checks, each with whether it holds.
pub fn checks(r: &Results) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    if let Some((_, s)) = r.fig_a.iter().find(|(e, _)| e.stem == "mpnet") {
        let (w, st) = (s.windows.within(5.0), s.stateful.within(5.0));
        let interval = |e: &Errors| {
            let (lo, hi) = e.within_interval(5.0);
            format!("{}-{}", pct(lo), pct(hi))
        };
        out.push((
            format!(
                "MP-Net >= 90 % within 5 mm at SNR 5: {} % in 4 s windows, {} % over whole pours \
                 (95 % intervals over pours: {} and {} %)",
                pct(w),
                pct(st),
                interval(&s.windows),
                interval(&s.stateful)
            ),
            w >= 0.9 && st >= 0.9,
        ));
    }
    let find = |label: &str| r.fig_b_banded.iter().find(|(b, _)| b.label == label);
    if let (Some((_, mp)), Some((_, ap))) = (find("MP-Net"), find("AP-Net")) {
        let gaps = window_gaps(mp, ap);
        let worst = gaps.iter().copied().fold(f64::INFINITY, f64::min);
        out.push((
            format!(
                "MP-Net at or above AP-Net at every SNR: smallest gap {} points",
                pct(worst)
            ),
            worst >= 0.0,
        ));
        // The SNR <= -15 dB where the gap is smallest, by its index.
        let weakest = (0..gaps.len().min(SNRS_B_DB.len()))
            .filter(|&i| SNRS_B_DB[i] <= -15.0)
            .min_by(|&i, &j| gaps[i].total_cmp(&gaps[j]));
        let low_worst = weakest.map_or(f64::INFINITY, |i| gaps[i]);
        let interval = weakest.map_or(String::new(), |i| {
            let (lo, hi) = mp[i].windows.gap_interval(&ap[i].windows, 5.0);
            format!(
                " (at {} dB; 95 % interval over pours {}-{})",
                SNRS_B_DB[i],
                pct(lo),
                pct(hi)
            )
        });
        out.push((
            format!(
                "MP-Net >= 20 points above AP-Net at SNR <= -15: smallest gap {} points{interval}",
                pct(low_worst)
            ),
            low_worst >= 0.2,
        ));
    }
    out
}

/// A table of the share within 5 mm per SNR, windows and whole pours per row.
fn snr_table(md: &mut String, rows: &[(&str, &[Scores])]) {
    let mut header = String::from("| model |");
    let mut rule = String::from("|---|");
    for s in SNRS_B_DB {
        let _ = write!(header, " {s} dB |");
        rule.push_str("---|");
    }
    let _ = writeln!(md, "{header}\n{rule}");
    for (label, per_snr) in rows {
        for (name, stateful) in [("windows", false), ("whole", true)] {
            let _ = write!(md, "| {label} ({name}) |");
            for s in *per_snr {
                let errs = if stateful { &s.stateful } else { &s.windows };
                let _ = write!(md, " {} |", pct(errs.within(5.0)));
            }
            md.push('\n');
        }
    }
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
         The paper trains one model per SNR. Here each modality has two, each answering the \
         band it was trained for: from {BAND_SPLIT_DB} dB up the models of (a) (trained on \
         0..20 dB and clean), below it an MP-Net and an AP-Net trained on -20..20 dB (5 dB \
         steps) and clean; FT-Net does not hear. The checks above use this table's windows.\n\n\
         ![Fig. 7 (b)](fig7b.png)\n"
    );
    let rows: Vec<(&str, &[Scores])> = r
        .fig_b_banded
        .iter()
        .map(|(b, s)| (b.label, s.as_slice()))
        .collect();
    snr_table(&mut md, &rows);
    let _ = writeln!(
        md,
        "\nThe -20..20 dB models alone, at every SNR (one model for all SNRs):\n"
    );
    let rows: Vec<(&str, &[Scores])> = r
        .fig_b
        .iter()
        .filter(|(e, _)| e.stem != "ftnet")
        .map(|(e, s)| (e.stem, s.as_slice()))
        .collect();
    snr_table(&mut md, &rows);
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
    let per_snr_series = |label: String, per_snr: &[Scores], emphasised: bool| Series {
        label,
        points: SNRS_B_DB
            .iter()
            .zip(per_snr)
            .map(|(snr, s)| (*snr, 100.0 * s.windows.within(5.0)))
            .collect(),
        emphasised,
    };
    let mut fig_b: Vec<Series> = r
        .fig_b_banded
        .iter()
        .map(|(b, s)| per_snr_series(b.label.to_owned(), s, b.label == "MP-Net"))
        .collect();
    fig_b.extend(
        r.fig_b
            .iter()
            .filter(|(e, _)| e.stem != "ftnet")
            .map(|(e, s)| per_snr_series(format!("{} (one -20..20 dB model)", e.label), s, false)),
    );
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Scores with `within5` of the window frames under 5 mm (100 frames).
    fn scores(within5: f64) -> Scores {
        let n = 100;
        let good = (within5 * n as f64).round() as usize;
        let abs_mm = (0..n).map(|i| if i < good { 1.0 } else { 9.0 }).collect();
        Scores {
            windows: Errors {
                abs_mm,
                ..Errors::default()
            },
            stateful: Errors::default(),
        }
    }

    fn row(per_snr: [f64; 9]) -> Vec<Scores> {
        per_snr.into_iter().map(scores).collect()
    }

    fn results(mp: [f64; 9], ap: [f64; 9]) -> Results {
        Results {
            fig_a: Vec::new(),
            fig_b: Vec::new(),
            fig_b_banded: vec![(FIG_B_BANDED[0], row(mp)), (FIG_B_BANDED[1], row(ap))],
            containers: Vec::new(),
            heldout_pours: 0,
        }
    }

    #[test]
    fn each_snr_is_answered_by_the_model_trained_for_its_band() {
        let mp = FIG_B_BANDED[0];
        assert_eq!(mp.stem_at(-20.0), "mpnet-wide");
        assert_eq!(mp.stem_at(-5.0), "mpnet-wide");
        assert_eq!(mp.stem_at(0.0), "mpnet");
        assert_eq!(mp.stem_at(20.0), "mpnet");
        assert_eq!(
            FIG_B_BANDED[2].stem_at(-20.0),
            FIG_B_BANDED[2].stem_at(20.0)
        );
    }

    #[test]
    fn snr_checks_hold_only_when_mp_net_leads_by_enough() {
        let ap = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.8];
        let lead = [0.35, 0.45, 0.4, 0.5, 0.6, 0.7, 0.8, 0.8, 0.8];
        let holds: Vec<bool> = checks(&results(lead, ap)).iter().map(|c| c.1).collect();
        assert_eq!(holds, [true, true]);
        // 19 points at -15 dB: above AP-Net everywhere, not by 20 where asked.
        let short = [0.35, 0.39, 0.4, 0.5, 0.6, 0.7, 0.8, 0.8, 0.8];
        let holds: Vec<bool> = checks(&results(short, ap)).iter().map(|c| c.1).collect();
        assert_eq!(holds, [true, false]);
        // One point below AP-Net at 20 dB.
        let behind = [0.35, 0.45, 0.4, 0.5, 0.6, 0.7, 0.8, 0.8, 0.79];
        let holds: Vec<bool> = checks(&results(behind, ap)).iter().map(|c| c.1).collect();
        assert_eq!(holds, [false, true]);
    }
}
