//! The STFT against independent reference vectors computed with numpy and
//! scipy (`tests/reference/make_stft_reference.py`, output committed).

use pour_features::frames::mpnet_stft;

#[derive(serde::Deserialize)]
struct Reference {
    sample_rate: u32,
    n_fft: usize,
    hop: usize,
    signal: Vec<f32>,
    magnitudes: Vec<Vec<f64>>,
}

#[test]
fn stft_matches_numpy_to_1e_4_relative() {
    let text = include_str!("reference/stft.json");
    let r: Reference = serde_json::from_str(text).unwrap();
    assert_eq!((r.sample_rate, r.n_fft, r.hop), (16_000, 512, 256));
    let ours = mpnet_stft().frames(&r.signal);
    assert_eq!(ours.len(), r.magnitudes.len());
    let mut worst: f64 = 0.0;
    for (a, b) in ours.iter().zip(&r.magnitudes) {
        assert_eq!(a.len(), b.len());
        // Relative to each bin, with bins far below the frame's peak (where
        // f32 rounding of the peak dominates) judged against 1 % of the peak.
        let peak = b.iter().copied().fold(0.0, f64::max);
        for (x, y) in a.iter().zip(b) {
            let rel = (f64::from(*x) - y).abs() / y.abs().max(0.01 * peak);
            worst = worst.max(rel);
        }
    }
    assert!(worst <= 1e-4, "worst relative error {worst:e}");
}
