//! Recorded streams played back as if live. Sans-IO: a [`Timeline`] holds a
//! recording's messages in the order they became available (the acquisition
//! time of their newest sample); a [`Player`] hands them out re-stamped to
//! host time, lap after lap, with sample indices and sequence numbers that
//! keep counting so a consumer sees one continuous stream, not restarts.
//!
//! The shells ([`crate::load`] and the replay agent) only sleep until
//! [`Player::next_due_ns`] and publish what [`Player::pop`] returns.

use std::sync::Arc;

use pour_proto::v1::{CellInfo, PourMetadata};
use pour_recording::PourRecording;
use pour_sim::wire::WireMessage;

use crate::wire;

const NS_PER_S: f64 = 1e9;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error("the recording has no audio frames to replay")]
    NoAudio,
    #[error("audio frame {sequence} has sample rate 0")]
    ZeroRate { sequence: u64 },
}

#[derive(Debug, Clone)]
struct Entry {
    /// When the message is complete, ns after the timeline's start.
    due_ns: i64,
    msg: WireMessage,
}

/// A recording's messages ordered by availability, one lap long.
#[derive(Debug, Clone)]
pub struct Timeline {
    entries: Vec<Entry>,
    /// Acquisition time of the first audio sample (the timeline's zero), ns.
    origin_ns: i64,
    /// One lap: the audio's duration, ns.
    period_ns: i64,
    audio_samples: u64,
    ft_samples: u64,
    /// Messages per lap of each stream (audio, ft, scale, truth), for sequences.
    counts: [u64; 4],
    metadata: Option<PourMetadata>,
}

fn duration_ns(samples: usize, rate_hz: f64) -> i64 {
    (samples as f64 * NS_PER_S / rate_hz).round() as i64
}

impl Timeline {
    /// The timeline of one cell's recording. Audio sets the lap length; other
    /// streams' messages past the audio's end are left out, so laps join.
    pub fn from_recording(rec: &PourRecording) -> Result<Self, ReplayError> {
        let first = rec.audio.first().ok_or(ReplayError::NoAudio)?;
        let origin_ns = first.first_sample_time_ns;
        let mut entries = Vec::new();
        let mut audio_samples = 0u64;
        let mut end_ns = origin_ns;
        for a in &rec.audio {
            if a.sample_rate_hz == 0 {
                return Err(ReplayError::ZeroRate {
                    sequence: a.sequence,
                });
            }
            let n = a.pcm_s16le.len() / 2;
            let end = a.first_sample_time_ns + duration_ns(n, f64::from(a.sample_rate_hz));
            end_ns = end_ns.max(end);
            audio_samples = audio_samples.max(a.first_sample_index + n as u64);
            entries.push(Entry {
                due_ns: end - origin_ns,
                msg: WireMessage::Audio(a.clone()),
            });
        }
        let period_ns = end_ns - origin_ns;
        let mut ft_rate = 0.0f64;
        for f in &rec.ft {
            let rate = f64::from(f.sample_rate_hz).max(1.0);
            ft_rate = rate;
            let end = f.first_sample_time_ns + duration_ns(f.samples.len(), rate);
            if end - origin_ns <= period_ns {
                entries.push(Entry {
                    due_ns: (end - origin_ns).max(0),
                    msg: WireMessage::Ft(f.clone()),
                });
            }
        }
        let within = |t: i64| (0..=period_ns).contains(&(t - origin_ns));
        for s in rec.scale.iter().filter(|s| within(s.time_ns)) {
            entries.push(Entry {
                due_ns: s.time_ns - origin_ns,
                msg: WireMessage::Scale(*s),
            });
        }
        for t in rec.truth.iter().filter(|t| within(t.time_ns)) {
            entries.push(Entry {
                due_ns: t.time_ns - origin_ns,
                msg: WireMessage::Truth(*t),
            });
        }
        // Stable: messages due together keep the recording's order.
        entries.sort_by_key(|e| e.due_ns);
        let mut counts = [0u64; 4];
        for e in &entries {
            counts[wire::slot(&e.msg)] += 1;
        }
        Ok(Self {
            entries,
            origin_ns,
            period_ns: period_ns.max(1),
            audio_samples,
            ft_samples: (period_ns as f64 * ft_rate / NS_PER_S).round() as u64,
            counts,
            metadata: rec.metadata.clone(),
        })
    }

    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn metadata(&self) -> Option<&PourMetadata> {
        self.metadata.as_ref()
    }

    /// What the cell's `info` queryable answers while this timeline plays.
    pub fn cell_info(&self, site: &str, cell: &str, agent: &str) -> CellInfo {
        let meta = self.metadata.clone().unwrap_or_default();
        CellInfo {
            site: site.to_owned(),
            cell: cell.to_owned(),
            container: meta.container,
            liquid: meta.liquid,
            pour_height_mm: meta.pour_height_mm,
            audio_sample_rate_hz: pour_features::contract::SAMPLE_RATE_HZ,
            ft_sample_rate_hz: pour_sim::cell::FT_RATE_HZ as f32,
            has_scale: self.counts[2] > 0,
            simulated: meta.simulated,
            description: format!("replay of {} pour {}", meta.recipe, meta.pour_index),
            agents: vec![agent.to_owned()],
            // A recording holds no thermometer's reading.
            air_temperature_c: None,
        }
    }
}

/// Plays a timeline from host time `start_ns`, entering it `phase_ns` into
/// the first lap (so many players of one timeline do not pour in lockstep).
#[derive(Debug, Clone)]
pub struct Player {
    timeline: Arc<Timeline>,
    /// Host time of the current lap's zero.
    lap_start_ns: i64,
    lap: u64,
    pos: usize,
}

impl Player {
    pub fn new(timeline: Arc<Timeline>, start_ns: i64, phase_ns: i64) -> Self {
        let phase = phase_ns.rem_euclid(timeline.period_ns);
        let pos = timeline.entries.partition_point(|e| e.due_ns < phase);
        let mut p = Self {
            lap_start_ns: start_ns - phase,
            timeline,
            lap: 0,
            pos,
        };
        p.wrap();
        p
    }

    fn wrap(&mut self) {
        if self.pos >= self.timeline.entries.len() {
            self.pos = 0;
            self.lap += 1;
            self.lap_start_ns += self.timeline.period_ns;
        }
    }

    /// Laps completed so far.
    pub fn lap(&self) -> u64 {
        self.lap
    }

    /// Host time at which the next message is complete and may be published.
    pub fn next_due_ns(&self) -> i64 {
        self.lap_start_ns + self.timeline.entries.get(self.pos).map_or(0, |e| e.due_ns)
    }

    /// The next message, stamped for the current lap.
    pub fn pop(&mut self) -> WireMessage {
        let tl = &self.timeline;
        let mut msg = tl.entries[self.pos].msg.clone();
        let shift = self.lap_start_ns - tl.origin_ns;
        let lap = self.lap;
        let seq = |slot: usize, s: u64| s + lap * tl.counts[slot];
        match &mut msg {
            WireMessage::Audio(a) => {
                a.first_sample_time_ns += shift;
                a.first_sample_index += lap * tl.audio_samples;
                a.sequence = seq(0, a.sequence);
            }
            WireMessage::Ft(f) => {
                f.first_sample_time_ns += shift;
                f.first_sample_index += lap * tl.ft_samples;
                f.sequence = seq(1, f.sequence);
            }
            WireMessage::Scale(s) => {
                s.time_ns += shift;
                s.sequence = seq(2, s.sequence);
            }
            WireMessage::Truth(t) => {
                t.time_ns += shift;
                t.sequence = seq(3, t.sequence);
            }
        }
        self.pos += 1;
        self.wrap();
        msg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::{AudioFrame, ScaleReading, Wrench, WrenchBatch};

    const T0: i64 = 5_000_000_000;

    /// 10 audio hops of 16 ms with aligned F/T batches and a scale reading.
    fn recording() -> PourRecording {
        let mut rec = PourRecording::default();
        for k in 0..10u64 {
            let t = T0 + k as i64 * 16_000_000;
            rec.audio.push(AudioFrame {
                pcm_s16le: vec![0; 512],
                sample_rate_hz: pour_features::contract::SAMPLE_RATE_HZ,
                first_sample_time_ns: t,
                sequence: k,
                first_sample_index: k * 256,
                device: "test".into(),
            });
            rec.ft.push(WrenchBatch {
                samples: vec![Wrench::default(); 8],
                sample_rate_hz: pour_features::contract::FT_RATE_HZ as f32,
                first_sample_time_ns: t,
                sequence: k,
                first_sample_index: k * 8,
                ..WrenchBatch::default()
            });
        }
        rec.scale.push(ScaleReading {
            mass_g: 12.0,
            time_ns: T0 + 50_000_000,
            ..ScaleReading::default()
        });
        rec
    }

    #[test]
    fn messages_come_out_when_complete_and_laps_continue_the_streams() {
        let tl = Arc::new(Timeline::from_recording(&recording()).unwrap());
        assert_eq!(tl.period_ns(), 160_000_000);
        assert_eq!(tl.len(), 21);
        let start = 1_000_000_000_000;
        let mut p = Player::new(tl, start, 0);
        let mut audio = Vec::new();
        let mut ft = Vec::new();
        let mut last_due = i64::MIN;
        while audio.len() < 25 {
            let due = p.next_due_ns();
            assert!(due >= last_due, "due times never go back");
            last_due = due;
            match p.pop() {
                WireMessage::Audio(a) => {
                    // Due when its last sample has been acquired.
                    assert_eq!(due, a.first_sample_time_ns + 16_000_000);
                    audio.push(a);
                }
                WireMessage::Ft(f) => ft.push(f),
                _ => {}
            }
        }
        for (k, a) in audio.iter().enumerate() {
            assert_eq!(a.sequence, k as u64);
            assert_eq!(a.first_sample_index, k as u64 * 256);
            assert_eq!(a.first_sample_time_ns, start + k as i64 * 16_000_000);
        }
        for (k, f) in ft.iter().enumerate() {
            assert_eq!(f.first_sample_index, k as u64 * 8);
            assert_eq!(f.first_sample_time_ns, start + k as i64 * 16_000_000);
        }
        assert_eq!(p.lap(), 2);
    }

    #[test]
    fn a_phase_enters_the_timeline_part_way() {
        let tl = Arc::new(Timeline::from_recording(&recording()).unwrap());
        let start = 2_000_000_000_000;
        let mut p = Player::new(tl, start, 100_000_000);
        // The first hop complete at or after 100 ms into the lap: hop 6 (96..112 ms).
        let WireMessage::Audio(a) = p.pop() else {
            panic!("audio first")
        };
        assert_eq!(a.sequence, 6);
        assert_eq!(a.first_sample_time_ns, start - 100_000_000 + 96_000_000);
    }

    #[test]
    fn a_recording_without_audio_is_refused() {
        let mut rec = recording();
        rec.audio.clear();
        assert_eq!(
            Timeline::from_recording(&rec).unwrap_err(),
            ReplayError::NoAudio
        );
    }
}
