"""Realistic artifacts injected into a recording at known times (benchmark and tests).

- blink: a fast-rise / slow-decay deflection (peak after 100 ms, ~0.5 s long) of 100-200 uV on
  the frontal-polar channels, decaying over anterior-frontal (x0.6) and frontal (x0.3) rows;
- EMG: a 20-60 Hz band-limited Gaussian burst (Hann envelope, 0.5-1 s) on the temporal
  channels (jaw clench / temporalis), RMS 20-40 uV at its peak channel;
- pop: an electrode pop, a step of 300-1000 uV on one random channel decaying with a time
  constant of 0.3-1 s (impedance change).

Note what the engine sees of them: its 5-15 Hz band-pass + derivative passes about 0.1% of a
blink's energy (it lies below 5 Hz) and about 0.1% of a 20-60 Hz burst's (gain 0.1 at 20 Hz,
0.03 at 25 Hz); a pop's step is broadband and partly passes (docs/adaptation.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfilt

BLINK_ROWS = (
    (("Fp1", "Fpz", "Fp2"), 1.0),
    (("AF7", "AF3", "AFz", "AF4", "AF8"), 0.6),
    (("F7", "F5", "F3", "F1", "Fz", "F2", "F4", "F6", "F8"), 0.3),
)
EMG_CHANNELS = (("T7", "T8", "T9", "T10"), 1.0), (("FT7", "FT8", "TP7", "TP8"), 0.6)


@dataclass(frozen=True)
class Injected:
    start: int  # first sample of the artifact
    stop: int  # one past its last sample
    kind: str  # "blink" | "emg"


def _weights(channels, rows) -> np.ndarray:
    w = np.zeros(len(channels))
    pos = {c.upper(): i for i, c in enumerate(channels)}
    for names, g in rows:
        for nm in names:
            if nm.upper() in pos:
                w[pos[nm.upper()]] = g
    return w


def blink(sfreq: float, amplitude: float) -> np.ndarray:
    t = np.arange(int(round(0.5 * sfreq))) / sfreq
    tp, k = 0.1, 2.0
    return amplitude * (t / tp) ** k * np.exp(k * (1 - t / tp))


def emg(sfreq: float, duration: float, rms: float, rng: np.random.Generator) -> np.ndarray:
    n = int(round(duration * sfreq))
    hi = min(60.0, 0.45 * sfreq)
    sos = butter(4, [20.0, hi], btype="bandpass", fs=sfreq, output="sos")
    pad = int(sfreq)
    x = sosfilt(sos, rng.standard_normal(n + pad))[pad:]
    x *= np.hanning(n)
    return x * rms / np.sqrt(np.mean(x**2) * 2)  # Hann: peak RMS ~ sqrt(2) x mean RMS


def pop(sfreq: float, amplitude: float, tau: float) -> np.ndarray:
    t = np.arange(int(round(3 * tau * sfreq))) / sfreq
    return amplitude * np.exp(-t / tau)


def inject(
    data: np.ndarray, sfreq: float, channels, every_s: float = 6.0, start_s: float = 25.0, seed: int = 0,
    kinds: tuple[str, ...] = ("blink", "emg"),
) -> tuple[np.ndarray, list[Injected]]:
    """A copy of ``data`` (samples x channels, uV) with an artifact every ``every_s`` seconds
    (+-1 s jitter, ``kinds`` in turn) from ``start_s``; and where they are."""
    rng = np.random.default_rng(seed)
    out = np.array(data, dtype=np.float64, copy=True)
    wb, we = _weights(channels, BLINK_ROWS), _weights(channels, EMG_CHANNELS)
    events: list[Injected] = []
    t = start_s
    k = 0
    while True:
        a = int(round((t + rng.uniform(-1.0, 1.0)) * sfreq))
        kind = kinds[k % len(kinds)]
        if kind == "blink":
            s, w = blink(sfreq, rng.uniform(100.0, 200.0)), wb
        elif kind == "emg":
            s = emg(sfreq, rng.uniform(0.5, 1.0), rng.uniform(20.0, 40.0), rng)
            w = we * rng.uniform(0.8, 1.2, len(we))
        elif kind == "pop":
            s, w = pop(sfreq, rng.uniform(300.0, 1000.0), rng.uniform(0.3, 1.0)), np.zeros(len(channels))
            w[rng.integers(len(channels))] = 1.0
        else:
            raise ValueError(f"unknown artifact kind {kind!r}")
        if a + len(s) > len(out):
            break
        out[a : a + len(s)] += s[:, None] * w[None, :]
        events.append(Injected(a, a + len(s), kind))
        t += every_s
        k += 1
    return out, events


def inband_snr(clean: np.ndarray, injected: np.ndarray, sfreq: float, engine, window: int | None = None) -> np.ndarray:
    """Per window (ending at each output sample): max over channels of the energy the injected
    signal carries through the engine's DSP divided by the EEG's own (the chain is linear, so
    the artifact's share of a window is exact). 0 where no artifact reaches the window."""
    from daemon.core.engine import make_chain

    n = clean.shape[1]
    w = window or engine.features.window
    ya = make_chain(engine, n, sfreq).process(injected - clean)
    yc = make_chain(engine, n, sfreq).process(clean)

    def energy(y: np.ndarray) -> np.ndarray:
        c = np.concatenate([np.zeros((1, n)), np.cumsum(y**2, axis=0)])
        e = np.full((len(y), n), np.nan)
        e[w - 1 :] = c[w:] - c[:-w]
        return e

    ea, ec = energy(ya), energy(yc)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.nanmax(np.where(ec > 0, ea / ec, 0.0), axis=1, initial=0.0)
    r[: w - 1] = np.nan
    return r
