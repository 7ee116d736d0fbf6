//! What a simulated cell publishes, in the wire schemas: the same messages a
//! real cell's agents send (16 kHz audio hops, 500 Hz F/T in batches of 8,
//! 1 Hz scale readings), plus the simulator's ground truth. Sans-IO: the
//! dataset generator writes them to MCAP, the sim agent publishes them.

use pour_features::resample::{MODEL_RATE_HZ, ResampleError, StreamingResampler};
use pour_proto::keys::Stream;
use pour_proto::pcm::encode_s16le;
use pour_proto::v1::{AudioFrame, GroundTruth, PourMetadata, ScaleReading, Wrench, WrenchBatch};

use crate::cell::{Cell, FT_RATE_HZ, StepOutput, Truth};
use crate::params::PourParams;

/// Samples per published audio frame (one 16 ms hop at 16 kHz).
pub const AUDIO_HOP: usize = pour_features::contract::HOP;
/// F/T samples per published batch (one 16 ms hop at 500 Hz).
pub const FT_BATCH: usize = pour_features::contract::FT_PER_FRAME;

/// One message for one of the cell's streams.
#[derive(Debug, Clone, PartialEq)]
pub enum WireMessage {
    Audio(AudioFrame),
    Ft(WrenchBatch),
    Scale(ScaleReading),
    Truth(GroundTruth),
}

impl WireMessage {
    pub fn stream(&self) -> Stream {
        match self {
            WireMessage::Audio(_) => Stream::Audio,
            WireMessage::Ft(_) => Stream::Ft,
            WireMessage::Scale(_) => Stream::Scale,
            WireMessage::Truth(_) => Stream::Truth,
        }
    }

    /// Acquisition time the message refers to, ns.
    pub fn time_ns(&self) -> i64 {
        match self {
            WireMessage::Audio(m) => m.first_sample_time_ns,
            WireMessage::Ft(m) => m.first_sample_time_ns,
            WireMessage::Scale(m) => m.time_ns,
            WireMessage::Truth(m) => m.time_ns,
        }
    }
}

/// Turns [`StepOutput`]s into wire messages, timestamped from sample counts
/// anchored at `t0_ns` (the host time of simulated time zero).
#[derive(Debug)]
pub struct WireEncoder {
    t0_ns: i64,
    /// Host time of the current [`Cell`]'s time zero (scale and truth are
    /// stamped from the cell's clock); moves on with [`Self::next_cell`].
    cell_t0_ns: i64,
    resampler: StreamingResampler,
    audio: Vec<f32>,
    audio_index: u64,
    audio_seq: u64,
    ft: Vec<[f32; 6]>,
    ft_index: u64,
    ft_seq: u64,
    scale_seq: u64,
    truth_seq: u64,
    device: String,
}

fn ns_at(t0_ns: i64, index: u64, rate: f64) -> i64 {
    t0_ns + (index as f64 * 1e9 / rate).round() as i64
}

impl WireEncoder {
    pub fn new(mic_rate_hz: u32, t0_ns: i64) -> Result<Self, ResampleError> {
        Ok(Self {
            t0_ns,
            cell_t0_ns: t0_ns,
            resampler: StreamingResampler::new(mic_rate_hz, MODEL_RATE_HZ)?,
            audio: Vec::with_capacity(4 * AUDIO_HOP),
            audio_index: 0,
            audio_seq: 0,
            ft: Vec::with_capacity(4 * FT_BATCH),
            ft_index: 0,
            ft_seq: 0,
            scale_seq: 0,
            truth_seq: 0,
            device: format!("sim@{mic_rate_hz}Hz"),
        })
    }

    /// The next steps come from a new [`Cell`] (the next pour of a cell that
    /// keeps running) that starts where the last one, `elapsed_s` long,
    /// ended: the streams go on without a jump in time, index or sequence.
    pub fn next_cell(&mut self, elapsed_s: f64) {
        self.cell_t0_ns += (elapsed_s * 1e9).round() as i64;
    }

    /// Emits every message completed by this step, the truth at its end last.
    pub fn encode(
        &mut self,
        step: &StepOutput,
        mut emit: impl FnMut(WireMessage),
    ) -> Result<(), ResampleError> {
        let audio = &mut self.audio;
        self.resampler
            .push(&step.audio, |block| audio.extend_from_slice(block))?;
        let mut taken = 0;
        while self.audio.len() - taken >= AUDIO_HOP {
            let hop = &self.audio[taken..taken + AUDIO_HOP];
            emit(WireMessage::Audio(AudioFrame {
                pcm_s16le: encode_s16le(hop),
                sample_rate_hz: MODEL_RATE_HZ,
                first_sample_time_ns: ns_at(self.t0_ns, self.audio_index, f64::from(MODEL_RATE_HZ)),
                sequence: self.audio_seq,
                first_sample_index: self.audio_index,
                device: self.device.clone(),
            }));
            self.audio_index += AUDIO_HOP as u64;
            self.audio_seq += 1;
            taken += AUDIO_HOP;
        }
        self.audio.drain(..taken);

        self.ft.extend_from_slice(&step.ft);
        let mut taken = 0;
        while self.ft.len() - taken >= FT_BATCH {
            let samples = self.ft[taken..taken + FT_BATCH]
                .iter()
                .map(|w| Wrench::from_array(*w))
                .collect();
            emit(WireMessage::Ft(WrenchBatch {
                samples,
                sample_rate_hz: FT_RATE_HZ as f32,
                first_sample_time_ns: ns_at(self.t0_ns, self.ft_index, FT_RATE_HZ),
                sequence: self.ft_seq,
                first_sample_index: self.ft_index,
                sensor_status: 0,
                lost_samples: 0,
            }));
            self.ft_index += FT_BATCH as u64;
            self.ft_seq += 1;
            taken += FT_BATCH;
        }
        self.ft.drain(..taken);

        for reading in &step.scale {
            emit(WireMessage::Scale(ScaleReading {
                mass_g: reading.mass_g,
                stable: reading.stable,
                time_ns: self.cell_t0_ns + (reading.time_s * 1e9).round() as i64,
                sequence: self.scale_seq,
                net: false,
            }));
            self.scale_seq += 1;
        }
        emit(WireMessage::Truth(truth_message(
            &step.truth,
            self.cell_t0_ns,
            self.truth_seq,
        )));
        self.truth_seq += 1;
        Ok(())
    }
}

/// The wire form of the ground truth.
pub fn truth_message(t: &Truth, t0_ns: i64, sequence: u64) -> GroundTruth {
    GroundTruth {
        time_ns: t0_ns + (t.time_s * 1e9).round() as i64,
        h_air_mm: t.h_air_mm as f32,
        liquid_height_mm: t.liquid_height_mm as f32,
        target_volume_ml: t.target_volume_ml as f32,
        source_volume_ml: t.source_volume_ml as f32,
        in_flight_ml: t.in_flight_ml as f32,
        spilled_ml: t.spilled_ml as f32,
        flow_ml_s: t.flow_ml_s as f32,
        tilt_deg: t.tilt_deg as f32,
        target_liquid_mass_g: t.target_liquid_mass_g as f32,
        source_liquid_mass_g: t.source_liquid_mass_g as f32,
        f1_hz: t.f1_hz as f32,
        sequence,
    }
}

/// The metadata of a cell's pour: scenario and every randomised parameter.
pub fn pour_metadata(
    cell: &Cell,
    recipe: &str,
    pour_index: u64,
    stop_fraction: f64,
) -> PourMetadata {
    let s = cell.scenario();
    let noise = s.noise.as_ref();
    PourMetadata {
        recipe: recipe.to_owned(),
        pour_index,
        seed: s.seed,
        simulated: true,
        container: Some(s.container.to_spec()),
        liquid: s.liquid.name.to_owned(),
        source: s.source.name().to_owned(),
        spout: s.spout,
        pour_height_mm: s.pour_height_mm as f32,
        initial_fill_mm: s.initial_fill_mm as f32,
        stop_fraction: stop_fraction as f32,
        noise_kind: noise.map(|n| n.kind.name().to_owned()).unwrap_or_default(),
        snr_db: noise.map_or(0.0, |n| n.snr_db as f32),
        speaker_distances_m: noise
            .map(|n| n.speaker_distances_m.iter().map(|&d| d as f32).collect())
            .unwrap_or_default(),
        mic_rate_hz: s.mic_rate_hz,
        params: cell
            .params()
            .named_values()
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect(),
        site: String::new(),
        cell: String::new(),
    }
}

impl PourParams {
    /// Every parameter as ("group.name", value), for metadata and docs.
    pub fn named_values(&self) -> Vec<(&'static str, f64)> {
        macro_rules! named {
            ($out:ident, $group:literal, $s:expr, [$($f:ident),* $(,)?]) => {
                $( $out.push((concat!($group, ".", stringify!($f)), $s.$f)); )*
            };
        }
        let mut out = Vec::with_capacity(64);
        let a = &self.acoustic;
        named!(
            out,
            "acoustic",
            a,
            [
                air_temp_c,
                end_correction,
                q_scale,
                direct_gain,
                cavity_gain,
                tube_lowpass_ratio,
                bubble_rate,
                bubble_r_min_mm,
                bubble_r_max_mm,
                bubble_q,
                entrain_speed_m_s,
                jet_noise_gain,
                mic_highpass_hz,
                mic_lowpass_hz,
                mic_peak_hz,
                mic_peak_db,
                mic_gain,
                mic_distance_m,
                mic_self_noise,
                room_rt60_s,
                room_wet,
                room_size,
                transient_rate_hz,
                transient_gain,
                max_q,
            ]
        );
        let f = &self.flow;
        named!(
            out,
            "flow",
            f,
            [discharge_coeff, irregularity, glug_depth, glug_hz]
        );
        let t = &self.ft;
        named!(
            out,
            "ft",
            t,
            [
                tool_mass_kg,
                axis_elevation_deg,
                axis_yaw_deg,
                force_noise_n,
                torque_noise_nm,
                slosh_hz,
                slosh_damping,
                lever_m,
            ]
        );
        const BIAS: [&str; 6] = [
            "ft.bias_fx",
            "ft.bias_fy",
            "ft.bias_fz",
            "ft.bias_tx",
            "ft.bias_ty",
            "ft.bias_tz",
        ];
        out.extend(BIAS.into_iter().zip(t.bias));
        let s = &self.scale;
        named!(
            out,
            "scale",
            s,
            [delay_s, settle_s, offset_g, gain_error, noise_g, phase_s]
        );
        let r = &self.robot;
        named!(
            out,
            "robot",
            r,
            [approach_deg_s, stop_decel_deg_s2, return_deg_s, reaction_s]
        );
        out
    }
}
