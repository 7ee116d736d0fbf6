//! The aligner on the messages a simulated cell really publishes: the frames
//! it makes equal the training features of the same audio and F/T, whatever
//! the arrival order within the window; holes, stalls and bad input are
//! counted, never fatal.

use pour_features::contract::{
    AUDIO_BINS, FT_PER_FRAME, FT_RATE_HZ, FT_VALUES, Normalization, SAMPLE_RATE_HZ,
};
use pour_features::frames::clip_features;
use pour_inference::align::{AlignConfig, Aligner, Frame, Reject};
use pour_proto::v1::{AudioFrame, WrenchBatch};
use pour_sim::cell::{Cell, OpenLoop, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::wire::{WireEncoder, WireMessage};

const T0: i64 = 1_700_000_000_000_000_000;

/// `seconds` of a pour into container 1, as (audio, ft) messages in publish order.
fn messages(seconds: f64) -> Vec<WireMessage> {
    let scenario = Scenario::new(Container::builtin(1).unwrap(), 7);
    let mic = scenario.mic_rate_hz;
    let mut cell = Cell::new(scenario).unwrap();
    let mut enc = WireEncoder::new(mic, T0).unwrap();
    let mut driver = OpenLoop::new(0.5, 0.9);
    let mut out = StepOutput::default();
    let mut msgs = Vec::new();
    while cell.time_s() < seconds {
        driver.drive(&mut cell);
        cell.step(0.001, &mut out);
        enc.encode(&out, |m| {
            if matches!(m, WireMessage::Audio(_) | WireMessage::Ft(_)) {
                msgs.push(m);
            }
        })
        .unwrap();
    }
    msgs
}

fn now_of(m: &WireMessage) -> i64 {
    m.time_ns() + 20_000_000
}

fn align(msgs: &[WireMessage]) -> (Vec<Frame>, Aligner) {
    let mut al = Aligner::new(Normalization::PAPER, AlignConfig::default());
    let mut frames = Vec::new();
    for m in msgs {
        match m {
            WireMessage::Audio(a) => al.push_audio(a, now_of(m), &mut frames).unwrap(),
            WireMessage::Ft(f) => al.push_ft(f, now_of(m), &mut frames).unwrap(),
            _ => {}
        }
    }
    (frames, al)
}

/// Training's view of the same messages: concatenated audio and F/T.
fn training_features(msgs: &[WireMessage]) -> pour_features::frames::ClipFeatures {
    let mut audio = Vec::new();
    let mut ft = Vec::new();
    for m in msgs {
        match m {
            WireMessage::Audio(a) => {
                audio.extend(pour_proto::pcm::decode_s16le(&a.pcm_s16le).unwrap());
            }
            WireMessage::Ft(f) => ft.extend(f.samples.iter().map(|w| w.to_array())),
            _ => {}
        }
    }
    clip_features(&audio, &ft, &Normalization::PAPER)
}

fn assert_frames_match(frames: &[Frame], reference: &pour_features::frames::ClipFeatures) {
    assert!(
        frames.len() + 4 >= reference.frames,
        "{} frames of {}",
        frames.len(),
        reference.frames
    );
    for (k, f) in frames.iter().enumerate().take(reference.frames - 2) {
        assert_eq!(f.index, k as u64);
        assert_eq!(
            &f.audio[..],
            &reference.audio[k * AUDIO_BINS..(k + 1) * AUDIO_BINS],
            "audio of frame {k}"
        );
        assert_eq!(
            &f.ft[..],
            &reference.ft[k * FT_VALUES..(k + 1) * FT_VALUES],
            "F/T of frame {k}"
        );
        assert!(!f.ft_held);
    }
}

#[test]
fn in_order_streams_give_the_training_features() {
    let msgs = messages(3.0);
    let (frames, al) = align(&msgs);
    let reference = training_features(&msgs);
    assert!(reference.frames > 180);
    assert_frames_match(&frames, &reference);
    // Frame k is complete at (k * 256 + 512) / 16 kHz after the first sample.
    assert_eq!(frames[10].t_ns, T0 + (10 * 256 + 512) * 62_500);
    let s = al.stats();
    assert_eq!((s.audio_gaps, s.ft_gaps, s.restarts), (0, 0, 0));
}

#[test]
fn reordering_within_the_window_changes_nothing() {
    let msgs = messages(3.0);
    let mut shuffled = msgs.clone();
    // Swap neighbours and delay every 5th message by 2 positions (~32 ms).
    for i in (0..shuffled.len() - 3).step_by(5) {
        shuffled.swap(i, i + 1);
        shuffled.swap(i + 1, i + 3);
    }
    assert_ne!(shuffled, msgs);
    let (frames, al) = align(&shuffled);
    assert_frames_match(&frames, &training_features(&msgs));
    assert_eq!(al.stats().audio_gaps, 0);
}

#[test]
fn a_lost_audio_hop_is_filled_and_counted() {
    let msgs = messages(2.0);
    let lost = msgs
        .iter()
        .position(|m| matches!(m, WireMessage::Audio(a) if a.sequence == 40))
        .unwrap();
    let mut with_hole = msgs.clone();
    with_hole.remove(lost);
    let (frames, al) = align(&with_hole);
    assert_eq!(al.stats().audio_gaps, 1);
    // Frames keep their place in time across the hole.
    let (whole, _) = align(&msgs);
    assert!(frames.len() + 2 >= whole.len());
    for (a, b) in frames.iter().zip(&whole) {
        assert_eq!((a.index, a.t_ns), (b.index, b.t_ns));
    }
}

#[test]
fn frames_keep_coming_when_ft_stalls() {
    let msgs: Vec<WireMessage> = messages(2.0)
        .into_iter()
        .filter(|m| !matches!(m, WireMessage::Ft(f) if f.first_sample_time_ns > T0 + 1_000_000_000))
        .collect();
    let (mut frames, mut al) = align(&msgs);
    let last_audio = msgs
        .iter()
        .rev()
        .find(|m| matches!(m, WireMessage::Audio(_)))
        .unwrap();
    al.poll(last_audio.time_ns() + 200_000_000, &mut frames);
    assert!(frames.len() >= 118, "{}", frames.len());
    let held = frames.iter().filter(|f| f.ft_held).count();
    assert!(held > 50, "held {held}");
    assert!(frames.windows(2).all(|w| w[1].index == w[0].index + 1));
}

#[test]
fn bad_messages_are_refused_with_a_reason() {
    let mut al = Aligner::new(Normalization::PAPER, AlignConfig::default());
    let mut out = Vec::new();
    let audio = |rate, bytes: usize, t| AudioFrame {
        pcm_s16le: vec![0; bytes],
        sample_rate_hz: rate,
        first_sample_time_ns: t,
        ..AudioFrame::default()
    };
    assert_eq!(
        al.push_audio(&audio(44_100, 512, T0), T0, &mut out),
        Err(Reject::AudioRate(44_100))
    );
    assert_eq!(
        al.push_audio(&audio(SAMPLE_RATE_HZ, 511, T0), T0, &mut out),
        Err(Reject::OddPcm(511))
    );
    assert_eq!(
        al.push_audio(&audio(SAMPLE_RATE_HZ, 0, T0), T0, &mut out),
        Err(Reject::Empty)
    );
    assert!(matches!(
        al.push_audio(&audio(SAMPLE_RATE_HZ, 1 << 20, T0), T0, &mut out),
        Err(Reject::Oversized { .. })
    ));
    assert!(matches!(
        al.push_audio(
            &audio(SAMPLE_RATE_HZ, 512, T0 + 3_600_000_000_000),
            T0,
            &mut out
        ),
        Err(Reject::FarFromNow { .. })
    ));
    let mut ft = WrenchBatch {
        samples: vec![Default::default(); FT_PER_FRAME],
        sample_rate_hz: FT_RATE_HZ as f32,
        first_sample_time_ns: T0,
        ..WrenchBatch::default()
    };
    ft.samples[3].force_z_n = f32::NAN;
    assert_eq!(al.push_ft(&ft, T0, &mut out), Err(Reject::NonFinite));
    ft.samples[3].force_z_n = f32::INFINITY;
    assert_eq!(al.push_ft(&ft, T0, &mut out), Err(Reject::NonFinite));
    // Finite but beyond any sensor (the review's 3e38 N): refused, not fed
    // to the model's state.
    ft.samples[3].force_z_n = 3e38;
    assert!(matches!(
        al.push_ft(&ft, T0, &mut out),
        Err(Reject::OutOfRange(_))
    ));
    ft.samples[3].force_z_n = 1.0;
    ft.samples[5].torque_x_nm = -2e4;
    assert!(matches!(
        al.push_ft(&ft, T0, &mut out),
        Err(Reject::OutOfRange(_))
    ));
    ft.samples[5].torque_x_nm = 0.0;
    ft.samples[3].force_z_n = 1.0;
    ft.sample_rate_hz = 1000.0;
    assert_eq!(al.push_ft(&ft, T0, &mut out), Err(Reject::FtRate(1000.0)));
    // A duplicate is late, and the aligner still works afterwards.
    assert_eq!(
        al.push_audio(&audio(SAMPLE_RATE_HZ, 512, T0), T0, &mut out),
        Ok(())
    );
    assert_eq!(
        al.push_audio(&audio(SAMPLE_RATE_HZ, 512, T0), T0, &mut out),
        Err(Reject::Late { index: 0 })
    );
    assert!(out.is_empty());
}
