import numpy as np
import pytest
from scipy.signal import sosfilt

from daemon.core.dsp import (
    SignalChain,
    StreamingBandpass,
    StreamingDerivative,
    StreamingResampler,
    rational_ratio,
)


def chunked(proc, x, rng, max_chunk=37):
    out, i = [], 0
    while i < len(x):
        n = int(rng.integers(1, max_chunk))
        out.append(proc(x[i : i + n]))
        i += n
    return np.concatenate(out)


@pytest.mark.parametrize("fs_in", [250.0, 256.0, 500.0, 128.0, 1000.0])
def test_resampler_is_chunking_invariant(fs_in):
    rng = np.random.default_rng(1)
    x = rng.standard_normal((3000, 4))
    whole = StreamingResampler(fs_in, 160.0, 4).process(x)
    pieces = chunked(StreamingResampler(fs_in, 160.0, 4).process, x, rng)
    assert whole.shape == pieces.shape
    assert len(whole) == int(np.ceil(3000 * 160.0 / fs_in))
    np.testing.assert_allclose(pieces, whole, rtol=0, atol=1e-12)


def test_resampler_keeps_amplitude_and_frequency_of_10hz_sine():
    fs_in, f0 = 250.0, 10.0
    t = np.arange(int(20 * fs_in)) / fs_in
    y = StreamingResampler(fs_in, 160.0, 1).process(np.sin(2 * np.pi * f0 * t)[:, None])[:, 0]
    steady = y[320:]  # past the FIR start-up
    assert abs(np.max(np.abs(steady)) - 1.0) < 0.01
    # Frequency: fit the phase slope of the analytic signal at exactly f0.
    n = np.arange(len(steady))
    best = max(np.linspace(9.9, 10.1, 2001), key=lambda f: abs(np.sum(steady * np.exp(-2j * np.pi * f * n / 160.0))))
    assert abs(best - f0) < 1e-3


def test_resampler_passthrough_at_model_rate():
    x = np.random.default_rng(0).standard_normal((100, 3))
    r = StreamingResampler(160.0, 160.0, 3)
    assert r.passthrough
    np.testing.assert_array_equal(r.process(x), x)


def test_rational_ratio_refuses_irrational_rates():
    assert rational_ratio(250.0, 160.0) == (16, 25)
    with pytest.raises(ValueError):
        rational_ratio(np.pi * 100, 160.0)


def test_bandpass_keeps_state_across_chunks():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((2000, 5)) + 50.0  # a DC offset: initial state must absorb it
    whole = StreamingBandpass((5.0, 15.0), 160.0, 4, 5).process(x)
    pieces = chunked(StreamingBandpass((5.0, 15.0), 160.0, 4, 5).process, x, rng)
    np.testing.assert_allclose(pieces, whole, rtol=0, atol=1e-12)
    # Same as scipy's sosfilt with the steady-state initial condition; causal (no look-ahead).
    bp = StreamingBandpass((5.0, 15.0), 160.0, 4, 5)
    ref, _ = sosfilt(bp.sos, x, axis=0, zi=bp._zi_unit[:, :, None] * x[0][None, None, :])
    np.testing.assert_allclose(whole, ref, atol=1e-12)
    assert abs(whole[100:].mean()) < 0.05  # DC removed


def test_bandpass_passes_band_and_rejects_outside():
    t = np.arange(3200) / 160.0
    gain = {}
    for f in (1.0, 10.0, 40.0):
        y = StreamingBandpass((5.0, 15.0), 160.0, 4, 1).process(np.sin(2 * np.pi * f * t)[:, None])
        gain[f] = np.abs(y[800:]).max()
    assert gain[10.0] > 0.95 and gain[1.0] < 0.05 and gain[40.0] < 0.05


def test_derivative_across_chunks():
    x = np.cumsum(np.random.default_rng(3).standard_normal((50, 2)), axis=0)
    d = StreamingDerivative()
    y = np.concatenate([d.process(x[:7]), d.process(x[7:8]), d.process(x[8:])])
    np.testing.assert_allclose(y[1:], np.diff(x, axis=0))
    assert np.all(y[0] == 0)


def test_signal_chain_chunking_invariant_with_resampling():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((2500, 3))
    whole = SignalChain(3, 250.0, 160.0, (5.0, 15.0), 4, True).process(x)
    pieces = chunked(SignalChain(3, 250.0, 160.0, (5.0, 15.0), 4, True).process, x, rng)
    np.testing.assert_allclose(pieces, whole, rtol=0, atol=1e-12)
