//! A recording reads back exactly what was written, and broken files are
//! refused with an error naming the file and the problem.

use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::*;
use pour_recording::{PourRecording, PourWriter, ReadError, Recording};

fn cell() -> CellId {
    CellId::new("sim", "cell-0").unwrap()
}

fn write_sample(path: &std::path::Path) {
    let c = cell();
    let mut w = PourWriter::create(path).unwrap();
    let meta = PourMetadata {
        recipe: "test".into(),
        seed: 7,
        simulated: true,
        params: [("a.b".to_owned(), 1.5)].into_iter().collect(),
        ..Default::default()
    };
    w.write_metadata(1_000, &meta).unwrap();
    for i in 0..100u64 {
        let t = 1_000_000 + i * 16_000_000;
        let audio = AudioFrame {
            pcm_s16le: vec![(i % 256) as u8; 512],
            sample_rate_hz: 16_000,
            first_sample_time_ns: t as i64,
            sequence: i,
            first_sample_index: i * 256,
            device: "sim".into(),
        };
        w.write(&c.stream(Stream::Audio), t, &audio).unwrap();
        let ft = WrenchBatch {
            samples: vec![
                Wrench {
                    force_x_n: i as f32,
                    ..Default::default()
                };
                8
            ],
            sample_rate_hz: 500.0,
            first_sample_time_ns: t as i64,
            sequence: i,
            ..Default::default()
        };
        w.write(&c.stream(Stream::Ft), t, &ft).unwrap();
        let truth = GroundTruth {
            time_ns: t as i64,
            h_air_mm: 100.0 - i as f32,
            ..Default::default()
        };
        w.write(&c.stream(Stream::Truth), t, &truth).unwrap();
        if i % 60 == 0 {
            let s = ScaleReading {
                mass_g: i as f64,
                time_ns: t as i64,
                ..Default::default()
            };
            w.write(&c.stream(Stream::Scale), t, &s).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn every_stream_and_the_metadata_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pour.mcap");
    write_sample(&path);
    let rec = PourRecording::read(&path).unwrap();
    assert_eq!(rec.audio.len(), 100);
    assert_eq!(rec.ft.len(), 100);
    assert_eq!(rec.truth.len(), 100);
    assert_eq!(rec.scale.len(), 2);
    assert_eq!(rec.audio[42].sequence, 42);
    assert_eq!(rec.ft[99].samples[0].force_x_n, 99.0);
    assert_eq!(rec.truth[10].h_air_mm, 90.0);
    let meta = rec.metadata.unwrap();
    assert_eq!((meta.recipe.as_str(), meta.seed), ("test", 7));
    assert_eq!(meta.params["a.b"], 1.5);
    let times = &rec.times_ns["audio"];
    assert!(times.windows(2).all(|w| w[0] < w[1]));
}

#[test]
fn broken_and_missing_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.mcap");
    let e = Recording::read(&missing).unwrap_err();
    assert!(matches!(e, ReadError::Io { .. }) && e.to_string().contains("nope.mcap"));

    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, b"definitely not an mcap file").unwrap();
    let e = Recording::read(&garbage).unwrap_err();
    assert!(matches!(e, ReadError::Mcap { .. }), "{e}");

    // A message whose bytes are not the type its channel claims.
    let wrong = dir.path().join("wrong.mcap");
    let mut w = PourWriter::create(&wrong).unwrap();
    let not_audio = ScaleReading {
        mass_g: 1.0,
        ..Default::default()
    };
    w.write(&cell().stream(Stream::Audio), 1, &not_audio)
        .unwrap();
    w.finish().unwrap();
    let e = Recording::read(&wrong).unwrap_err();
    assert!(matches!(e, ReadError::Schema { .. }), "{e}");
    assert!(e.to_string().contains("pour.v1.AudioFrame"));
}

#[test]
fn files_with_several_cells_keep_them_apart() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("site.mcap");
    let mut w = PourWriter::create(&path).unwrap();
    for name in ["a", "b"] {
        let c = CellId::new("site", name).unwrap();
        w.write(&c.stream(Stream::Scale), 5, &ScaleReading::default())
            .unwrap();
    }
    w.finish().unwrap();
    let rec = Recording::read(&path).unwrap();
    assert_eq!(rec.cells.len(), 2);
    assert!(matches!(
        PourRecording::read(&path),
        Err(ReadError::CellCount { found: 2, .. })
    ));
}

mod live {
    use pour_proto::Message;
    use pour_proto::keys::{CellId, Stream};
    use pour_proto::v1::{GroundTruth, WrenchBatch};
    use pour_recording::Recording;
    use pour_recording::live::{LiveRecorder, Rotation};

    const S: i64 = 1_000_000_000;

    fn truth(i: u64) -> Vec<u8> {
        GroundTruth {
            h_air_mm: i as f32,
            sequence: i,
            ..GroundTruth::default()
        }
        .encode_to_vec()
    }

    #[test]
    fn live_samples_rotate_and_bad_ones_are_counted_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let id = CellId::new("lab", "c1").unwrap();
        let key = id.stream(Stream::Truth);
        let mut rec = LiveRecorder::new(
            dir.path(),
            "lab",
            Rotation {
                max_bytes: u64::MAX,
                max_ns: 10 * S,
            },
        );
        for i in 0..30 {
            rec.push(&key, &truth(i), i as i64 * S).unwrap();
        }
        rec.push(&key, &[0xff, 0xff, 0x01], 30 * S).unwrap();
        rec.push(&id.agent_status("sim").unwrap(), b"{}", 30 * S)
            .unwrap();
        rec.push(
            &id.stream(Stream::Ft),
            &WrenchBatch::default().encode_to_vec(),
            30 * S,
        )
        .unwrap();
        assert_eq!((rec.stats.malformed, rec.stats.skipped), (1, 1));
        let files = rec.finish().unwrap();
        assert_eq!(files.len(), 4, "a new file every 10 s: {files:?}");
        let mut seen = Vec::new();
        for f in &files {
            let r = Recording::read(f).unwrap();
            seen.extend(r.cells[&id].truth.iter().map(|t| t.sequence));
        }
        assert_eq!(seen, (0..30).collect::<Vec<u64>>());
    }

    #[test]
    fn a_file_cut_short_keeps_everything_flushed_before_the_cut() {
        let dir = tempfile::tempdir().unwrap();
        let id = CellId::new("lab", "c1").unwrap();
        let key = id.stream(Stream::Truth);
        let mut rec = LiveRecorder::new(dir.path(), "lab", Rotation::default());
        // 5 s at 100 messages per second; chunks close every second.
        for i in 0..500u64 {
            rec.push(&key, &truth(i), i as i64 * S / 100).unwrap();
        }
        let path = rec.current().unwrap().to_owned();
        // Killed here: no summary, no footer, the last chunk never written.
        std::mem::forget(rec);
        let bytes = std::fs::read(&path).unwrap();
        assert!(
            Recording::from_bytes(&bytes, "cut").is_err(),
            "not a complete file"
        );
        let r = Recording::recover(&path).unwrap();
        let got = r.cells[&id].truth.len();
        assert!(got >= 400, "lost at most the last second: {got} of 500");
        let seqs: Vec<u64> = r.cells[&id].truth.iter().map(|t| t.sequence).collect();
        assert_eq!(seqs, (0..got as u64).collect::<Vec<_>>());
        // And cut in the middle of a chunk as well.
        std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
        let r = Recording::recover(&path).unwrap();
        assert!(r.cells[&id].truth.len() >= 300);
    }
}
