//! A dataset pour written to MCAP reads back as a real cell's streams.

use std::io::Cursor;

use pour_proto::pcm::decode_s16le;
use pour_recording::{PourWriter, Recording};
use pour_sim::OpenLoopStop;
use pour_sim::dataset::recipe;
use pour_sim_io::record::{dataset_cell, record_pour};

#[test]
fn a_recorded_pour_has_every_stream_contiguous_and_consistent() {
    let spec = recipe("heldout", 5, None).unwrap().remove(0);
    let mut writer = PourWriter::new(Cursor::new(Vec::new())).unwrap();
    let recorded = record_pour(&spec, &mut writer).unwrap();
    let bytes = writer.finish().unwrap().into_inner();
    let file = Recording::from_bytes(&bytes, "memory").unwrap();
    assert_eq!(file.skipped_messages, 0);
    let rec = &file.cells[&dataset_cell()];

    let meta = rec.metadata.as_ref().unwrap();
    assert_eq!(meta.recipe, "heldout");
    assert_eq!(
        meta.container.as_ref().unwrap().id,
        spec.scenario.container.id
    );
    assert_eq!(meta.seed, spec.scenario.seed);
    assert!(meta.params.len() > 40, "{} params", meta.params.len());

    // Audio: 256-sample hops at 16 kHz on one sample clock.
    assert!(
        rec.audio
            .iter()
            .all(|a| a.sample_rate_hz == 16_000 && a.pcm_s16le.len() == 512)
    );
    for (i, a) in rec.audio.iter().enumerate() {
        assert_eq!(
            (a.sequence, a.first_sample_index),
            (i as u64, 256 * i as u64)
        );
    }
    let t0 = rec.audio[0].first_sample_time_ns;
    let last = rec.audio.last().unwrap();
    let expect = t0 + (last.first_sample_index as f64 / 16_000.0 * 1e9).round() as i64;
    assert!((last.first_sample_time_ns - expect).abs() <= 1);
    let seconds = rec.audio.len() as f64 * 256.0 / 16_000.0;
    assert!(
        (seconds - recorded.seconds).abs() < 0.1,
        "{seconds} vs {}",
        recorded.seconds
    );
    let loud = rec
        .audio
        .iter()
        .map(|a| decode_s16le(&a.pcm_s16le).unwrap())
        .filter(|s| (s.iter().map(|x| x * x).sum::<f32>() / s.len() as f32).sqrt() > 1e-3);
    assert!(loud.count() > 500, "too few audible frames");

    // F/T: batches of 8 at 500 Hz, contiguous.
    for (i, b) in rec.ft.iter().enumerate() {
        assert_eq!((b.samples.len(), b.first_sample_index), (8, 8 * i as u64));
    }
    assert!((rec.ft.len() as f64 * 8.0 / 500.0 - recorded.seconds).abs() < 0.05);

    // Scale about once a second; its gain matches the truth's liquid mass.
    let n_scale = rec.scale.len() as f64;
    assert!(
        (n_scale - recorded.seconds).abs() <= 1.5,
        "{n_scale} readings"
    );
    let gained = rec.scale.last().unwrap().mass_g - rec.scale[0].mass_g;
    let truth = rec.truth.last().unwrap();
    let initial = rec.truth[0].target_liquid_mass_g;
    assert!((gained - f64::from(truth.target_liquid_mass_g - initial)).abs() < 5.0);
    // A timed pour stops on its timer, below the overflow guard; one that
    // reaches the guard first stops near it.
    let full = spec.scenario.container.volume_ml() * spec.stop_fraction;
    let volume = f64::from(truth.target_volume_ml);
    match recorded.stopped {
        Some(OpenLoopStop::Timer) => assert!(volume < full, "{volume} ml past the guard"),
        Some(OpenLoopStop::Full) => assert!((volume - full).abs() / full < 0.06),
        None => panic!("the pour was never stopped"),
    }
    assert!(rec.truth.windows(2).all(|w| w[0].time_ns < w[1].time_ns));
}
