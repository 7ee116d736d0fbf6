#!/usr/bin/env python3
"""Reference STFT magnitudes for pour-features, computed independently with
numpy and scipy. Run once; the output is committed:

    python3 features/tests/reference/make_stft_reference.py > features/tests/reference/stft.json

Signal: 2048 samples at 16 kHz of three sines plus deterministic noise.
STFT: scipy's periodic Hann window of 512, hop 256, no centring, |rfft|.
"""
import json

import numpy as np
from scipy.signal import get_window

RATE = 16_000
N_FFT = 512
HOP = 256

t = np.arange(2048) / RATE
rng = np.random.default_rng(20261213)
signal = (
    0.5 * np.sin(2 * np.pi * 440.0 * t)
    + 0.25 * np.sin(2 * np.pi * 1234.5 * t + 0.3)
    + 0.1 * np.sin(2 * np.pi * 5000.0 * t + 1.1)
    + 0.05 * rng.standard_normal(t.size)
).astype(np.float32)

window = get_window("hann", N_FFT)  # periodic ("fftbins=True") by default
frames = []
for start in range(0, signal.size - N_FFT + 1, HOP):
    seg = signal[start : start + N_FFT].astype(np.float64) * window
    frames.append(np.abs(np.fft.rfft(seg)).tolist())

print(json.dumps({
    "sample_rate": RATE,
    "n_fft": N_FFT,
    "hop": HOP,
    "signal": signal.tolist(),
    "magnitudes": frames,
}))
