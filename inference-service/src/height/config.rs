//! The height filter's settings, chosen on `pour-experiments sweep`.

/// Settings of the filter. Deserialisable with every field optional, so a
/// validation sweep can try one setting without a rebuild
/// (`pour-experiments sweep --height '{"model_drift_mm": 6}'`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeightConfig {
    /// Time constant of the average before the flow is established, s.
    pub guess_smoothing_s: f32,
    /// Standard deviation of one raw estimate about the truth, mm.
    pub model_noise_mm: f32,
    /// How fast the fill rate may change: the spectral density of its
    /// random walk, mm^2/s^3 (a bottle tilting on, a container widening).
    pub rate_walk_mm2_s3: f32,
    /// Standard deviation of the rate when the flow is established, mm/s.
    pub initial_rate_std_mm_s: f32,
    /// The scale's air column: its delay (display and load-cell filter), s...
    pub scale_delay_s: f32,
    /// ...less this while liquid falls: the jet's impact weighs about
    /// sqrt(2 h / g) of flow early (0.2 s from 250 mm). Chosen as the lag
    /// in flow, `scale_delay_s - jet_impact_s`, on the validation sweeps
    /// (c1-3 `--seeds 10`; c4-9 `--seeds 6`), mean |error| and bias: 0.8 s
    /// 1.35 mm +0.83 / 1.25 mm +0.44 (every container stopped early on
    /// average); 0.65 s 1.20 mm +0.37 / 1.19 mm -0.08; 0.5 s 1.16 mm -0.09
    /// / 1.27 mm -0.60...
    pub jet_impact_s: f32,
    /// ...its noise (accuracy, the delay's spread times the rate), mm...
    pub scale_noise_mm: f32,
    /// ...and its offset: the standard deviation at the flow's onset (what
    /// the container held is known only from the model), mm, and its walk,
    /// mm^2/s.
    pub scale_offset_std_mm: f32,
    pub scale_offset_walk_mm2_s: f32,
    /// The model's error is not white: once a scale weighs the pour, it is
    /// a state that wanders by this much (mm) over about this long (s), so
    /// that a model reading 10 mm long for a whole pour (the retrained
    /// MP-Net in the repeating mug) is held to the scale instead of
    /// overfilling. `pour-experiments sweep --seeds 30` scores faster,
    /// smaller wanders higher (issue 25's note); they overfill that mug.
    pub model_drift_mm: f32,
    pub model_drift_s: f32,
    /// ...and what is left of it from one hop to the next, mm.
    pub model_white_mm: f32,
    /// The model's error that no witness tells from the level, as a
    /// standard deviation, mm: part of the stated sigma then (the served
    /// model's card: about 92 % of held-out frames within 10 mm).
    pub model_error_unseen_mm: f32,
    /// How far the error of a model that hears only (its F/T missing)
    /// wanders, mm, over how long, s: an audio-only guess off the sounds
    /// it was trained on is off by tens of mm for much of a pour, so the
    /// resonance leads then.
    pub model_drift_without_ft_mm: f32,
    pub model_drift_without_ft_s: f32,
    /// The scale's offset when it weighs a container of known mass comes
    /// from the container's mass about its declared one, as a share (1 sd;
    /// a glass or mug of one make varies by a few per cent, and the
    /// simulator draws it so: `pour_sim::cell::CONTAINER_MASS_TOLERANCE`)...
    pub container_mass_tolerance: f32,
    /// ...and the scale's accuracy, g (1 sd); as an air column, through the
    /// container's cross-section at the level.
    pub scale_accuracy_g: f32,
    /// A scale reading this many standard deviations off outvotes the model.
    pub outvote_gate: f32,
    /// The model's noise when its F/T input is missing (held): a model
    /// trained on both senses guesses from sound alone, mm.
    pub model_noise_without_ft_mm: f32,
    /// The resonance's air column: the error of the assumed end
    /// correction at the flow's onset (0.1 r for a 35 mm rim), mm...
    pub physics_offset_std_mm: f32,
    /// ...its walk, mm^2/s (temperature drifting, a profile the quarter
    /// wave fits less well at some levels). `pour-experiments sweep --seeds
    /// 10 --height '{"physics_offset_walk_mm2_s": W}'` on the validation
    /// seeds, containers 1-3: W = 0.2 put 97.9 % of frames within 2 sigma
    /// (sigma 17 % too wide), 0.05 97.2 % with the same mean error, 0.0
    /// 94.7 % but the steel cup's 91.7 %; 0.05 keeps room for real rims.
    pub physics_offset_walk_mm2_s: f32,
    /// ...the least noise of one reading, mm (added to the tracker's)...
    pub physics_noise_floor_mm: f32,
    /// ...and the gate beyond which a reading is dropped, in sigmas.
    pub physics_gate: f32,
    /// An outvoted model is not listened to until its estimates have
    /// agreed with the filter (within 2 standard deviations) this long, s.
    pub rejoin_s: f32,
    /// The stated sigma is the filter's times this: the filter's noises are
    /// each a judgement, so their sum is calibrated as a whole on the
    /// validation sweeps (`pour-experiments sweep`'s "sigma x for 95 %"
    /// column), aiming at 95 % of frames within 2 sigma.
    pub sigma_calibration: f32,
}

impl HeightConfig {
    /// How late a scale reading shows the load while liquid falls, s.
    pub fn scale_lag_in_flow_s(&self) -> f32 {
        self.scale_delay_s - self.jet_impact_s
    }
}

impl Default for HeightConfig {
    fn default() -> Self {
        Self {
            guess_smoothing_s: 0.15,
            model_noise_mm: 4.0,
            rate_walk_mm2_s3: 4.0,
            initial_rate_std_mm_s: 5.0,
            scale_delay_s: 0.85,
            jet_impact_s: 0.2,
            scale_noise_mm: 2.0,
            scale_offset_std_mm: 8.0,
            scale_offset_walk_mm2_s: 0.5,
            model_drift_mm: 8.0,
            model_drift_s: 6.0,
            model_white_mm: 2.0,
            model_error_unseen_mm: 5.0,
            model_drift_without_ft_mm: 50.0,
            model_drift_without_ft_s: 10.0,
            container_mass_tolerance: 0.02,
            scale_accuracy_g: 1.0,
            outvote_gate: 4.0,
            model_noise_without_ft_mm: 60.0,
            physics_offset_std_mm: 4.0,
            physics_offset_walk_mm2_s: 0.05,
            physics_noise_floor_mm: 1.0,
            physics_gate: 4.0,
            rejoin_s: 1.0,
            sigma_calibration: 0.93,
        }
    }
}
