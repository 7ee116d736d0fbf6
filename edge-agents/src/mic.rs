//! Microphone capture, sans-IO: interleaved device samples become mono
//! 16 kHz `AudioFrame`s of one hop, through the shared resampler, stamped
//! from the sample count anchored once to the host clock (not from arrival:
//! callbacks jitter, the sample clock does not). When the host clock shows
//! that samples were lost (an overrun), the index jumps by what was lost, so
//! the consumer sees a gap instead of a slowly sliding time base.

use pour_features::resample::{MODEL_RATE_HZ, ResampleError, StreamingResampler};
use pour_proto::pcm::encode_s16le;
use pour_proto::v1::AudioFrame;

/// Samples per published frame (one 16 ms hop at 16 kHz).
pub const HOP: usize = pour_features::contract::HOP;
/// Host-clock lead over the sample clock that counts as lost samples, ns.
const SLIP_NS: i64 = 60_000_000;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MicStats {
    pub frames: u64,
    /// Device samples (per channel) received.
    pub samples: u64,
    /// Output samples skipped because the device lost input.
    pub lost_samples: u64,
    pub non_finite: u64,
}

#[derive(Debug)]
pub struct MicFramer {
    device_rate: u32,
    channels: usize,
    resampler: StreamingResampler,
    /// Host time of device sample 0 (after the last re-anchoring).
    anchor_ns: Option<i64>,
    /// Device samples since the anchor.
    device_index: u64,
    out: Vec<f32>,
    /// 16 kHz index of `out[0]`.
    out_index: u64,
    sequence: u64,
    device: String,
    pub stats: MicStats,
}

impl MicFramer {
    pub fn new(device_rate: u32, channels: usize, device: &str) -> Result<Self, ResampleError> {
        Ok(Self {
            device_rate,
            channels: channels.max(1),
            resampler: StreamingResampler::new(device_rate, MODEL_RATE_HZ)?,
            anchor_ns: None,
            device_index: 0,
            out: Vec::with_capacity(4 * HOP),
            out_index: 0,
            sequence: 0,
            device: device.to_owned(),
            stats: MicStats::default(),
        })
    }

    pub fn device_rate(&self) -> u32 {
        self.device_rate
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    fn out_time_ns(&self, index: u64) -> i64 {
        self.anchor_ns.unwrap_or(0) + (index as f64 * 1e9 / f64::from(MODEL_RATE_HZ)).round() as i64
    }

    /// A device buffer that ended at host time `now_ns`; complete hops go to `emit`.
    pub fn push(
        &mut self,
        interleaved: &[f32],
        now_ns: i64,
        mut emit: impl FnMut(AudioFrame),
    ) -> Result<(), ResampleError> {
        let frames = interleaved.len() / self.channels;
        if frames == 0 {
            return Ok(());
        }
        let rate = f64::from(self.device_rate);
        let span_ns = (frames as f64 * 1e9 / rate) as i64;
        let anchor = *self.anchor_ns.get_or_insert(now_ns - span_ns);
        // Where the sample clock says this buffer starts, against the host clock.
        let expected_start = anchor + (self.device_index as f64 * 1e9 / rate) as i64;
        let host_start = now_ns - span_ns;
        if host_start - expected_start > SLIP_NS {
            // Input was lost: what the resampler holds would straddle the
            // gap, so it starts afresh at the host time's sample index.
            self.device_index += ((host_start - expected_start) as f64 * rate / 1e9).round() as u64;
            let resumed =
                (self.device_index as f64 * f64::from(MODEL_RATE_HZ) / rate).round() as u64;
            let had = self.out_index + self.out.len() as u64;
            self.stats.lost_samples += resumed.saturating_sub(had);
            self.out.clear();
            self.out_index = resumed;
            self.resampler = StreamingResampler::new(self.device_rate, MODEL_RATE_HZ)?;
        }
        let mut mono = Vec::with_capacity(frames);
        for f in interleaved.chunks_exact(self.channels) {
            let mut s = f.iter().sum::<f32>() / self.channels as f32;
            if !s.is_finite() {
                self.stats.non_finite += 1;
                s = 0.0;
            }
            mono.push(s);
        }
        self.device_index += frames as u64;
        self.stats.samples += frames as u64;
        let out = &mut self.out;
        self.resampler
            .push(&mono, |block| out.extend_from_slice(block))?;
        let mut taken = 0;
        while self.out.len() - taken >= HOP {
            let hop = &self.out[taken..taken + HOP];
            let frame = AudioFrame {
                pcm_s16le: encode_s16le(hop),
                sample_rate_hz: MODEL_RATE_HZ,
                first_sample_time_ns: self.out_time_ns(self.out_index),
                sequence: self.sequence,
                first_sample_index: self.out_index,
                device: self.device.clone(),
            };
            emit(frame);
            self.sequence += 1;
            self.out_index += HOP as u64;
            self.stats.frames += 1;
            taken += HOP;
        }
        self.out.drain(..taken);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stereo_48k_becomes_16k_hops_timed_by_sample_count() {
        let mut m = MicFramer::new(48_000, 2, "test").unwrap();
        let mut frames = Vec::new();
        let t0 = 10_000_000_000;
        // One second in 10 ms buffers, with jittery arrival times.
        for k in 0..100i64 {
            let buf: Vec<f32> = (0..960)
                .map(|i| ((k * 480 + i / 2) as f32 * 0.05).sin() * 0.5)
                .collect();
            let jitter = (k % 3) * 2_000_000;
            m.push(&buf, t0 + (k + 1) * 10_000_000 + jitter, |f| frames.push(f))
                .unwrap();
        }
        assert!(frames.len() >= 58 && frames.len() <= 62, "{}", frames.len());
        for (k, f) in frames.iter().enumerate() {
            assert_eq!(f.first_sample_index, k as u64 * 256);
            assert_eq!(f.sequence, k as u64);
            // Timestamps follow the sample count, not the jitter.
            assert_eq!(f.first_sample_time_ns, t0 + k as i64 * 16_000_000);
        }
        assert_eq!(m.stats.lost_samples, 0);
    }

    #[test]
    fn an_overrun_becomes_a_gap_in_the_index() {
        let mut m = MicFramer::new(48_000, 1, "test").unwrap();
        let mut frames = Vec::new();
        let t0 = 10_000_000_000;
        for k in 0..50i64 {
            m.push(&vec![0.1; 480], t0 + (k + 1) * 10_000_000, |f| {
                frames.push(f)
            })
            .unwrap();
        }
        // 200 ms of input never arrive.
        for k in 70..120i64 {
            m.push(&vec![0.1; 480], t0 + (k + 1) * 10_000_000, |f| {
                frames.push(f)
            })
            .unwrap();
        }
        assert!(m.stats.lost_samples >= 3000 && m.stats.lost_samples <= 3400);
        let jump = frames
            .windows(2)
            .find(|w| w[1].first_sample_index - w[0].first_sample_index > 256)
            .expect("a gap");
        let gap_ns = jump[1].first_sample_time_ns - jump[0].first_sample_time_ns;
        assert!((200_000_000..=240_000_000).contains(&gap_ns), "{gap_ns}");
        // Time and index stay consistent after the gap.
        let last = frames.last().unwrap();
        assert_eq!(
            last.first_sample_time_ns,
            t0 + last.first_sample_index as i64 * 62_500
        );
    }
}
