//! A recorder that restarts goes on in a new file: the files of its earlier
//! run are kept whole, never truncated.

use pour_proto::Message;
use pour_proto::v1::ScaleReading;
use pour_recording::Recording;
use pour_recording::live::{LiveRecorder, Rotation};

fn record(dir: &std::path::Path, grams: &[f64]) -> Vec<std::path::PathBuf> {
    let mut rec = LiveRecorder::new(dir, "lab", Rotation::default());
    for (i, g) in grams.iter().enumerate() {
        let r = ScaleReading {
            mass_g: *g,
            time_ns: 1_000 + i as i64,
            sequence: i as u64,
            ..ScaleReading::default()
        };
        rec.push("pour/v1/lab/c1/scale", &r.encode_to_vec(), 1_000 + i as i64)
            .unwrap();
    }
    rec.finish().unwrap()
}

#[test]
fn a_restarted_recorder_never_overwrites_the_last_runs_file() {
    let dir = tempfile::tempdir().unwrap();
    let first = record(dir.path(), &[1.0, 2.0, 3.0]);
    let second = record(dir.path(), &[9.0]);
    assert_eq!(first.len(), 1);
    assert_eq!(second.len(), 1);
    assert_ne!(first[0], second[0], "a new name per start");
    let earlier = Recording::read(&first[0]).unwrap();
    let scale: Vec<f64> = earlier
        .cells
        .values()
        .flat_map(|c| c.scale.iter().map(|r| r.mass_g))
        .collect();
    assert_eq!(scale, vec![1.0, 2.0, 3.0], "the first run's file is whole");
}
