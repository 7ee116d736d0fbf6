//! Pours load into aligned training data, and a network learns from them.

use pour_features::contract::ModelKind;
use pour_model::augment::{NoiseBank, SnrMode};
use pour_model::data::{DataError, list_pours, load_pour};
use pour_model::eval;
use pour_model::net::NetConfig;
use pour_model::train::{self, Progress, TrainConfig};
use pour_recording::PourWriter;
use pour_sim::dataset::recipe;
use pour_sim_io::record::record_pour;

fn write_pours(dir: &std::path::Path, n: usize) {
    for spec in recipe("heldout", 11, None).unwrap().into_iter().take(n) {
        let path = dir.join(format!("pour-{:04}.mcap", spec.index));
        let mut w = PourWriter::create(&path).unwrap();
        record_pour(&spec, &mut w).unwrap();
        w.finish().unwrap();
    }
}

#[test]
fn a_dataset_pour_loads_with_labels_on_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    write_pours(dir.path(), 1);
    let files = list_pours(dir.path()).unwrap();
    let pour = load_pour(&files[0]).unwrap();
    let height = pour.container().unwrap().height_mm;
    assert_eq!(pour.frames(), (pour.audio.len() - 512) / 256 + 1);
    assert!(pour.ft.len() >= pour.frames() * 8);
    // Starts near empty (random initial fill below a third) and stops after
    // at least 15 % of the container has been poured (30-95 % full).
    assert!(pour.h_air_mm[0] > 0.6 * height && pour.h_air_mm[0] <= height + 0.01);
    let last = *pour.h_air_mm.last().unwrap();
    assert!(
        last < pour.h_air_mm[0] - 0.1 * height,
        "{} -> {last}",
        pour.h_air_mm[0]
    );
    assert!(last < 0.75 * height);
    assert!(pour.flowing.iter().filter(|f| **f).count() > 300);
    let (a, f) = pour.clip(100, 251);
    assert_eq!(a.len(), 250 * 256 + 512);
    assert_eq!(f.len(), 252 * 8);
}

#[test]
fn missing_and_corrupt_datasets_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(list_pours(dir.path()), Err(DataError::Empty(_))));
    assert!(matches!(
        list_pours(&dir.path().join("nope")),
        Err(DataError::List { .. })
    ));
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"\x89MCAP0\r\ngarbage").unwrap();
    let e = load_pour(&bad).unwrap_err();
    assert!(e.to_string().contains("bad.mcap"), "{e}");
}

struct Losses(Vec<f32>);

impl Progress for Losses {
    fn step(&mut self, _: usize, loss: f32) {
        self.0.push(loss);
    }
}

#[test]
fn a_small_network_learns_the_air_column() {
    let dir = tempfile::tempdir().unwrap();
    write_pours(dir.path(), 4);
    let pours: Vec<_> = list_pours(dir.path())
        .unwrap()
        .iter()
        .map(|p| load_pour(p).unwrap())
        .collect();
    let mut cfg = TrainConfig::new(ModelKind::MpNet);
    cfg.net = NetConfig {
        kind: ModelKind::MpNet,
        layers: 2,
        hidden: 16,
    };
    // Weights are drawn from the seed (1), so this run is the same every
    // time. The seed is not picked: with seeds 1..=5 the loss fell to
    // 0.43, 0.39, 0.23, 0.25 and 0.20 of its start.
    cfg.steps = 400;
    cfg.batch = 8;
    cfg.clip_frames = 40;
    cfg.long_every = 0;
    cfg.learning_rate = 1e-2;
    cfg.snr = SnrMode::Clean;
    let norm = train::measure_normalization(&pours);
    let mut losses = Losses(Vec::new());
    let trained = train::train(&pours, &cfg, norm, "test", &mut losses).unwrap();
    let first: f32 = losses.0[..5].iter().sum::<f32>() / 5.0;
    let last: f32 = losses.0[losses.0.len() - 5..].iter().sum::<f32>() / 5.0;
    assert!(last < 0.6 * first, "loss {first} -> {last}");
    // Evaluation in noise: every pour under each of the four kinds, and a
    // pour hears the same noise in any set, so two halves give the frames of
    // the whole.
    let bank = NoiseBank::new(5.0, 3);
    let noise = Some((&bank, 5.0));
    let all = eval::windows(&trained, &pours, 40, noise).unwrap();
    let mut halves = eval::windows(&trained, &pours[..2], 40, noise).unwrap();
    halves.extend(eval::windows(&trained, &pours[2..], 40, noise).unwrap());
    let sorted = |e: &eval::Errors| {
        let mut v = e.abs_mm.clone();
        v.sort_by(f32::total_cmp);
        v
    };
    assert_eq!(sorted(&all), sorted(&halves));
    let clean = eval::windows(&trained, &pours, 40, None).unwrap();
    assert!(!clean.abs_mm.is_empty());
    assert_eq!(all.abs_mm.len(), 4 * clean.abs_mm.len());
    // Checkpoints round-trip with the model info.
    let path = dir.path().join("m.safetensors");
    train::save(&trained, &path).unwrap();
    let back = train::load(&path).unwrap();
    assert_eq!(back.info, trained.info);
    std::fs::remove_file(path.with_extension("json")).unwrap();
    assert!(
        train::load(&path)
            .unwrap_err()
            .to_string()
            .contains("m.json")
    );
}
