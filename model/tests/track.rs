//! `pour-model track` on real recordings (data/real-audio, public clips of
//! water poured into containers whose geometry was not published), run as
//! a user runs it: each clip for an assumed cylinder 197 mm tall with a
//! 31.5 mm rim, without F/T. No level truth comes with the clips, so the
//! tests hold the track to what physics allows: an air column inside the
//! container, an uncertainty once the flow is heard, and an estimate that
//! rests on the resonance the clip itself rings at.
//!
//! Needs ONNX Runtime's library (`make test` sets ORT_DYLIB_PATH).

use std::path::{Path, PathBuf};
use std::process::Command;

use pour_features::resonance::physics::{OPEN_RIM_BETA, QuarterWave};

const HEIGHT_MM: f64 = 197.0;
const RIM_MM: f64 = 31.5;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn clips() -> Vec<PathBuf> {
    let mut clips: Vec<PathBuf> = std::fs::read_dir(repo().join("data/real-audio"))
        .expect("data/real-audio is in the repository")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "wav"))
        .collect();
    clips.sort();
    assert_eq!(clips.len(), 5, "{clips:?}");
    clips
}

/// One CSV row: column name to value.
type Row = std::collections::HashMap<String, f64>;

/// `pour-model track` on `wav` into `dir`; the CSV's header and rows.
fn track(wav: &Path, dir: &Path) -> (Vec<String>, Vec<Row>) {
    let container = dir.join("cylinder.json");
    std::fs::write(
        &container,
        format!(r#"{{"height_mm": {HEIGHT_MM}, "rim_radius_mm": {RIM_MM}}}"#),
    )
    .unwrap();
    let out = dir.join("track.csv");
    let status = Command::new(env!("CARGO_BIN_EXE_pour-model"))
        .arg("track")
        .arg("--audio")
        .arg(wav)
        .arg("--container")
        .arg(&container)
        .arg("--model")
        .arg(repo().join("models/mpnet.onnx"))
        .arg("--out")
        .arg(&out)
        .status()
        .expect("pour-model runs");
    assert!(
        status.success(),
        "pour-model track failed on {}",
        wav.display()
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(|v| v.parse::<f64>().unwrap()))
                .collect()
        })
        .collect();
    (header, rows)
}

#[test]
fn every_real_clip_gives_a_track_inside_the_container() {
    let dir = tempfile::tempdir().unwrap();
    for wav in clips() {
        let (header, rows) = track(&wav, dir.path());
        for column in [
            "t_s", "h_air_mm", "sigma_mm", "f1_hz", "salience", "f1_heard",
        ] {
            assert!(
                header.iter().any(|h| h == column),
                "{column} missing: {header:?}"
            );
        }
        let seconds = rows.last().unwrap()["t_s"];
        assert!(
            rows.len() as f64 > seconds / 0.016 * 0.95,
            "{} rows",
            rows.len()
        );
        let heard: Vec<&Row> = rows.iter().filter(|r| r["sigma_mm"] > 0.0).collect();
        assert!(
            heard.len() > rows.len() / 2,
            "{}: the flow was never established",
            wav.display()
        );
        for r in &heard {
            let h = r["h_air_mm"];
            assert!(
                (-10.0..=HEIGHT_MM + 10.0).contains(&h),
                "{}: {h} mm at {} s",
                wav.display(),
                r["t_s"]
            );
            assert!(
                r["sigma_mm"].is_finite() && r["sigma_mm"] < HEIGHT_MM / 2.0,
                "{r:?}"
            );
        }
    }
}

#[test]
fn without_ft_the_estimate_rests_on_the_resonance_of_the_clip() {
    let tube = QuarterWave {
        beta: OPEN_RIM_BETA,
        ..QuarterWave::new(RIM_MM)
    };
    let dir = tempfile::tempdir().unwrap();
    let mut judged = 0;
    for wav in clips() {
        let (_, rows) = track(&wav, dir.path());
        // Frames whose resonance was heard, stands out and implies an air
        // column of this container: the served estimate against that air
        // column (the issue's first measure of a model on real sound).
        let errors: Vec<f64> = rows
            .iter()
            .filter(|r| r["sigma_mm"] > 0.0 && r["f1_heard"] == 1.0 && r["salience"] >= 15.0)
            .filter_map(|r| {
                let air = tube.h_air_mm(r["f1_hz"]);
                (0.0..=HEIGHT_MM)
                    .contains(&air)
                    .then(|| (r["h_air_mm"] - air).abs())
            })
            .collect();
        if errors.len() < 50 {
            continue;
        }
        judged += 1;
        let mae = errors.iter().sum::<f64>() / errors.len() as f64;
        println!(
            "{}: {} frames, mean |served - resonance| {mae:.2} mm",
            wav.display(),
            errors.len()
        );
        assert!(
            mae < 6.0,
            "{}: {mae:.2} mm from its own resonance",
            wav.display()
        );
    }
    assert!(judged >= 2, "only {judged} clips rang in the container");
}
