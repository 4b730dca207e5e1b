"""Synthetic motor-intention EEG with a cue protocol: the embedded default source.

The model is a handful of cortical and artefact sources projected to the scalp by a smooth,
distance-based mixing (a Gaussian of the electrode-source distance on the unit head sphere):

- 1/f background: one source under each electrode, each a sum of AR(1) processes with
  log-spaced corner frequencies (equal power per octave gives a 1/f spectrum), broadly mixed;
- sensorimotor mu (~10-12 Hz) and beta (~20-24 Hz) rhythms from sources under C3 and C4,
  with slow spontaneous amplitude fluctuations;
- an occipito-parietal alpha rhythm (~10 Hz, overlapping mu: a realistic confounder);
- for every cued movement, a lateralised event-related desynchronisation (ERD) of mu/beta that
  starts before movement onset and is strongest over the contralateral hemisphere (left hand ->
  C4), a post-movement beta rebound, and a slow negative readiness-potential-like drift;
- eye blinks (frontal, Poisson), 50/60 Hz line noise with per-channel gains, sensor noise.

Everything is deterministic by seed. Samples are produced in fixed internal blocks with the
filter states carried over, so reading the stream in chunks of any size gives exactly the same
samples as generating the whole block at once.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import signal

from daemon.datasets import Event, Recording

if TYPE_CHECKING:  # the generator itself needs no bus; only stream_synthetic does
    from adapters.sources.publisher import StreamPublisher
    from daemon.wire import StreamInfo

#: The 64 EEGMMIDB channels (BCI2000 order) with standard 10-10 names.
EEGMMIDB_CHANNELS: tuple[str, ...] = (
    "FC5", "FC3", "FC1", "FCz", "FC2", "FC4", "FC6", "C5", "C3", "C1", "Cz", "C2", "C4", "C6",
    "CP5", "CP3", "CP1", "CPz", "CP2", "CP4", "CP6", "Fp1", "Fpz", "Fp2", "AF7", "AF3", "AFz",
    "AF4", "AF8", "F7", "F5", "F3", "F1", "Fz", "F2", "F4", "F6", "F8", "FT7", "FT8", "T7", "T8",
    "T9", "T10", "TP7", "TP8", "P7", "P5", "P3", "P1", "Pz", "P2", "P4", "P6", "P8", "PO7", "PO3",
    "POz", "PO4", "PO8", "O1", "Oz", "O2", "Iz",
)


class SyntheticError(ValueError):
    """Invalid synthetic-EEG parameters."""


@dataclass(frozen=True)
class CueProtocol:
    """Timing of the cued left/right protocol.

    Parameters
    ----------
    lead_in_s : float
        Rest before the first cue.
    rest_s : (float, float)
        Range of the uniformly drawn rest between two action periods.
    action_s : float
        Length of an action period (cue on screen, movement executed).
    balance_block : int
        Every block of this many trials holds as many left as right cues (shuffled); even.
    """

    lead_in_s: float = 2.0
    rest_s: tuple[float, float] = (3.5, 5.0)
    action_s: float = 4.0
    balance_block: int = 10

    def __post_init__(self) -> None:
        lo, hi = self.rest_s
        if not self.lead_in_s >= 0:
            raise SyntheticError(f"lead_in_s must be >= 0, got {self.lead_in_s}")
        if not 0.5 <= lo <= hi:
            raise SyntheticError(f"rest_s must be (min, max) with 0.5 <= min <= max, got {self.rest_s}")
        if not self.action_s >= 0.5:
            raise SyntheticError(f"action_s must be >= 0.5 s, got {self.action_s}")
        if self.balance_block < 2 or self.balance_block % 2:
            raise SyntheticError("balance_block must be an even number >= 2")


@dataclass(frozen=True)
class Trial:
    """One cue: rest from ``rest_onset`` to ``cue``, then ``label`` for ``duration`` samples.

    ``strength`` (0-1.3) scales this trial's ERD: subjects do not engage equally every time.
    """

    rest_onset: int
    cue: int
    duration: int
    label: str
    strength: float

    @property
    def end(self) -> int:
        return self.cue + self.duration


class CueSchedule:
    """An endless, lazily extended, seedable sequence of :class:`Trial`.

    Parameters
    ----------
    protocol : CueProtocol
    sfreq : float
    seed : int | numpy.random.SeedSequence
    """

    def __init__(self, protocol: CueProtocol, sfreq: float, seed: int | np.random.SeedSequence) -> None:
        self.protocol = protocol
        self.sfreq = float(sfreq)
        self._rng = np.random.default_rng(seed)
        self._trials: list[Trial] = []
        self._next_rest = 0
        self._first = True
        self._bag: list[str] = []

    def _extend(self) -> None:
        p, fs = self.protocol, self.sfreq
        if not self._bag:
            half = p.balance_block // 2
            self._bag = list(self._rng.permutation(["left"] * half + ["right"] * half))
        rest = p.lead_in_s if self._first else self._rng.uniform(*p.rest_s)
        self._first = False
        cue = self._next_rest + int(round(rest * fs))
        duration = int(round(p.action_s * fs))
        # Engagement varies from trial to trial; a few trials are nearly blank (lapses).
        strength = float(np.clip(self._rng.normal(0.8, 0.35), 0.0, 1.3))
        self._trials.append(Trial(self._next_rest, cue, duration, str(self._bag.pop()), strength))
        self._next_rest = cue + duration

    def covering(self, stop: int) -> list[Trial]:
        """All trials whose rest period starts before sample ``stop`` (plus one beyond)."""
        while not self._trials or self._trials[-1].rest_onset < stop:
            self._extend()
        return self._trials

    def overlapping(self, start: int, stop: int, before: int, after: int) -> list[Trial]:
        """Trials whose span ``[cue - before, end + after)`` overlaps ``[start, stop)``."""
        return [
            t for t in self.covering(stop + before)
            if t.cue - before < stop and t.end + after > start
        ]

    def events(self, start: int, stop: int, go_after: int | None = None) -> list[Event]:
        """Rest and cue events whose onset is in ``[start, stop)``, onsets relative to ``start``.

        ``go_after`` (samples) adds a ``go`` event that long after every cue: the study's
        "move" command, the moment the robot is asked to act (cued mode).
        """
        out = []
        for t in self.covering(stop + (go_after or 0)):
            if start <= t.rest_onset < stop:
                out.append(Event(t.rest_onset - start, t.cue - t.rest_onset, "rest"))
            if start <= t.cue < stop:
                out.append(Event(t.cue - start, t.duration, t.label))
            if go_after is not None and start <= t.cue + go_after < stop:
                out.append(Event(t.cue + go_after - start, 0, "go"))
        return sorted(out, key=lambda e: e.onset)


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of :class:`SyntheticEEG` (amplitudes in microvolts at the strongest electrode).

    The defaults give a classifier on 2 s windows of 5-15 Hz band-passed EEG an accuracy well
    above chance but far from perfect (see ``tests/test_sources_synthetic.py``).
    """

    sfreq: float = 160.0
    channels: tuple[str, ...] = EEGMMIDB_CHANNELS
    protocol: CueProtocol = field(default_factory=CueProtocol)
    background_uv: float = 10.0
    mu_uv: float = 9.0
    beta_uv: float = 3.0
    alpha_uv: float = 10.0
    noise_uv: float = 1.0
    line_uv: float = 2.0
    line_freq: float = 50.0
    blink_uv: float = 120.0
    blink_rate_hz: float = 0.2
    rp_uv: float = 5.0
    erd_depth: float = 0.7
    ipsi_ratio: float = 0.35
    beta_rebound: float = 0.4
    fluctuation: float = 0.3
    movement_delay_s: float = 1.0
    erd_lead_s: float = 0.75
    erd_ramp_s: float = 0.5
    block: int = 128
    flat_channels: tuple[str, ...] = ()  # electrodes that send a constant 0 uV (a lost contact)

    def __post_init__(self) -> None:
        if not self.sfreq >= 64:
            raise SyntheticError(f"sfreq must be >= 64 Hz (beta band), got {self.sfreq}")
        if not 0 < self.line_freq < self.sfreq / 2:
            raise SyntheticError(f"line_freq {self.line_freq} must be below Nyquist {self.sfreq / 2}")
        if not 0 <= self.erd_depth <= 1 or not 0 <= self.ipsi_ratio <= 1:
            raise SyntheticError("erd_depth and ipsi_ratio must be in [0, 1]")
        if len(set(self.channels)) != len(self.channels) or not self.channels:
            raise SyntheticError("channels must be unique and non-empty")
        if self.erd_lead_s > self.movement_delay_s:
            raise SyntheticError("the ERD cannot start before the cue (erd_lead_s > movement_delay_s)")
        if self.block < 1:
            raise SyntheticError("block must be >= 1")
        unknown = sorted(set(self.flat_channels) - set(self.channels))
        if unknown:
            raise SyntheticError(f"flat_channels {unknown} are not among the channels")
        for name in ("background_uv", "mu_uv", "beta_uv", "alpha_uv", "noise_uv", "line_uv",
                     "blink_uv", "blink_rate_hz", "rp_uv", "beta_rebound", "fluctuation"):
            if getattr(self, name) < 0:
                raise SyntheticError(f"{name} must be >= 0")


def electrode_positions(channels: tuple[str, ...] | list[str]) -> np.ndarray:
    """Unit-sphere positions (n, 3) of 10-05 channels (MNE's colin27 montage, sphere-fitted)."""
    import mne

    montage = mne.channels.make_standard_montage("colin27_1005")
    pos = {k.lower(): v for k, v in montage.get_positions()["ch_pos"].items()}
    missing = [c for c in channels if c.strip(".").lower() not in pos]
    if missing:
        raise SyntheticError(f"no 10-05 position for channels {missing}")
    # Least-squares sphere |p - c|^2 = r^2 through all montage points: 2 p.c + (r^2 - |c|^2) = |p|^2.
    allp = np.array(list(pos.values()))
    a = np.c_[2 * allp, np.ones(len(allp))]
    center = np.linalg.lstsq(a, (allp**2).sum(1), rcond=None)[0][:3]
    xyz = np.array([pos[c.strip(".").lower()] for c in channels]) - center
    return xyz / np.linalg.norm(xyz, axis=1, keepdims=True)


def gaussian_mixing(electrodes: np.ndarray, sources: np.ndarray, sigma: float) -> np.ndarray:
    """(n_electrodes, n_sources) gains exp(-d^2 / 2 sigma^2): smooth volume conduction."""
    d2 = ((electrodes[:, None, :] - sources[None, :, :]) ** 2).sum(-1)
    return np.exp(-d2 / (2 * sigma**2))


def _raised(x: np.ndarray) -> np.ndarray:
    """0 -> 1 raised-cosine ramp of x in [0, 1] (clipped outside)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))


class _Rhythm:
    """White noise through a 2nd-order band-pass, unit variance, state carried across blocks."""

    def __init__(
        self, freqs: np.ndarray, half_width: float, sfreq: float, rng: np.random.Generator | None = None
    ) -> None:
        self.sos = [
            signal.butter(2, [f - half_width, f + half_width], "bandpass", fs=sfreq, output="sos")
            for f in freqs
        ]
        impulse = np.zeros(int(20 * sfreq))
        impulse[0] = 1.0
        self.gain = np.array([1 / np.sqrt((signal.sosfilt(s, impulse) ** 2).sum()) for s in self.sos])
        self.zi = [np.zeros((s.shape[0], 2)) for s in self.sos]
        if rng is not None:  # start in steady state, not from silence: run 4 s of noise first
            self(rng.normal(size=(len(freqs), int(4 * sfreq))))

    def __call__(self, white: np.ndarray) -> np.ndarray:
        out = np.empty_like(white)
        for i, s in enumerate(self.sos):
            out[i], self.zi[i] = signal.sosfilt(s, white[i], zi=self.zi[i])
        return out * self.gain[:, None]


class SyntheticEEG:
    """Endless synthetic EEG stream with cued left/right movements.

    Parameters
    ----------
    config : SyntheticConfig
    seed : int
        Seeds everything: spatial layout, rhythms, artefacts and the cue schedule.

    Examples
    --------
    >>> gen = SyntheticEEG(seed=1)
    >>> x = gen.read(160)          # the first second, (160, 64) microvolts
    >>> cues = gen.schedule.events(0, 160)
    """

    def __init__(self, config: SyntheticConfig | None = None, seed: int = 0) -> None:
        self.config = cfg = config or SyntheticConfig()
        self.seed = seed
        fs = cfg.sfreq
        layout_ss, signal_ss, schedule_ss = np.random.SeedSequence(seed).spawn(3)
        layout = np.random.default_rng(layout_ss)
        self._rng = np.random.default_rng(signal_ss)
        self.schedule = CueSchedule(cfg.protocol, fs, schedule_ss)
        self.position = 0
        self._buffer = np.empty((0, len(cfg.channels)))

        el = electrode_positions(cfg.channels)
        n = len(el)
        # Background: a source under each electrode, broadly mixed, normalised per channel.
        bg = gaussian_mixing(el, el * 0.85, 0.45)
        self._bg_mix = bg / np.sqrt((bg**2).sum(1, keepdims=True)) * cfg.background_uv
        corners = np.geomspace(0.3, 45.0, 7)
        self._bg_a = np.exp(-2 * np.pi * corners / fs)
        # lfilter's state of y = a y' + g e is a * y': start in the stationary distribution.
        self._bg_zi = self._bg_a * self._rng.normal(size=(n, len(corners)))
        # Rhythm sources: mu L/R, beta L/R, alpha L/R (occipito-parietal).
        c3, c4 = self._source_at(el, cfg.channels, "C3"), self._source_at(el, cfg.channels, "C4")
        o1, o2 = self._source_at(el, cfg.channels, "PO3"), self._source_at(el, cfg.channels, "PO4")
        motor = gaussian_mixing(el, np.array([c3, c4]) * 0.9, 0.35)
        occipital = gaussian_mixing(el, np.array([o1, o2]) * 0.9, 0.4)
        self._mu_mix = motor * cfg.mu_uv
        self._beta_mix = motor * cfg.beta_uv
        self._alpha_mix = occipital * cfg.alpha_uv
        mu_f = layout.uniform(10.0, 12.0, 2)
        beta_f = layout.uniform(19.0, 24.0, 2)
        alpha_f = np.repeat(layout.uniform(9.0, 10.5), 2) + layout.uniform(-0.3, 0.3, 2)
        self._mu = _Rhythm(mu_f, 1.0, fs, self._rng)
        self._beta = _Rhythm(beta_f, 2.0, fs, self._rng)
        self._alpha = _Rhythm(alpha_f, 1.0, fs, self._rng)
        # Slow spontaneous amplitude fluctuations (log-amplitude AR(1), ~10 s time constant).
        self._fluct_a = np.exp(-2 * np.pi * 0.1 / fs)
        self._fluct_zi = self._rng.normal(size=6)
        # Readiness potential: central-midline source biased to the contralateral side.
        cz = self._source_at(el, cfg.channels, "Cz")
        self._rp_mix = gaussian_mixing(el, np.array([0.6 * cz + 0.4 * c3, 0.6 * cz + 0.4 * c4]) * 0.9, 0.4)
        self._rp_mix *= cfg.rp_uv / self._rp_mix.max()
        # Blinks: two eye sources in front of and below Fp1/Fp2.
        eyes = np.array([[-0.3, 1.0, -0.35], [0.3, 1.0, -0.35]])
        eyes /= np.linalg.norm(eyes, axis=1, keepdims=True)
        eye_mix = gaussian_mixing(el, eyes * 1.05, 0.35).sum(1)
        self._blink_gain = eye_mix / eye_mix.max() * cfg.blink_uv
        width = int(round(0.4 * fs))
        self._blink_shape = np.sin(np.pi * np.arange(width) / width) ** 2
        self._blink_tail = np.zeros(width)
        # Line noise: mostly common-mode, gains differ with electrode impedance.
        self._line_gain = cfg.line_uv * layout.lognormal(0.0, 0.5, n)
        self._line_phase = layout.uniform(-0.3, 0.3, n) + layout.uniform(0, 2 * np.pi)

    @staticmethod
    def _source_at(el: np.ndarray, channels: tuple[str, ...], name: str) -> np.ndarray:
        """Position of electrode ``name``, or of its 10-10 location when it is not recorded."""
        lower = [c.lower() for c in channels]
        if name.lower() in lower:
            return el[lower.index(name.lower())]
        return electrode_positions([name])[0]

    @property
    def channels(self) -> list[str]:
        return list(self.config.channels)

    @property
    def sfreq(self) -> float:
        return self.config.sfreq

    def read(self, n: int) -> np.ndarray:
        """The next ``n`` samples, (n, n_channels) float64 microvolts."""
        if n < 0:
            raise SyntheticError("n must be >= 0")
        parts, have = [self._buffer], self._buffer.shape[0]
        while have < n:
            parts.append(self._block(self.position + have, self.config.block))
            have += self.config.block
        buffer = np.concatenate(parts) if len(parts) > 1 else self._buffer
        out, self._buffer = buffer[:n], buffer[n:]
        self.position += n
        return out

    def generate(self, n_samples: int) -> Recording:
        """The next ``n_samples`` as a :class:`Recording` with the rest/left/right events."""
        start = self.position
        data = self.read(n_samples)
        return Recording(
            data, self.sfreq, self.channels, self.schedule.events(start, start + n_samples),
            subject=f"synthetic-{self.seed}", source=f"synthetic:seed={self.seed}",
        )

    def _modulations(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-sample mu gains (2, B), beta gains (2, B) and RP amplitudes (2, B) from the cues."""
        cfg, fs = self.config, self.config.sfreq
        mu = np.ones((2, idx.size))
        beta = np.ones((2, idx.size))
        rp = np.zeros((2, idx.size))
        before, after = 0, int(round(3.0 * fs))  # a trial shapes the EEG until 3 s after its end
        for t in self.schedule.overlapping(int(idx[0]), int(idx[-1]) + 1, before, after):
            sec = (idx - t.cue) / fs  # seconds since the cue
            on = cfg.movement_delay_s - cfg.erd_lead_s
            end = t.duration / fs
            erd = _raised((sec - on) / cfg.erd_ramp_s) * (1 - _raised((sec - end) / 0.5))
            rebound = np.exp(-0.5 * ((sec - end - 1.0) / 0.4) ** 2) * (sec > end)
            contra = 1 if t.label == "left" else 0  # source 0 = left hemisphere (C3), 1 = right
            depth = cfg.erd_depth * t.strength
            for side, w in ((contra, 1.0), (1 - contra, cfg.ipsi_ratio)):
                mu[side] *= 1 - depth * w * erd
                beta[side] *= (1 - depth * w * erd) * (1 + cfg.beta_rebound * t.strength * w * rebound)
            # RP-like drift: builds from the cue to movement onset, then relaxes over ~1 s.
            build = np.clip(sec / cfg.movement_delay_s, 0, 1) * (sec >= 0)
            relax = np.exp(-np.clip(sec - cfg.movement_delay_s, 0, None) / 0.5)
            rp[contra] -= t.strength * build * relax
            rp[1 - contra] -= 0.5 * t.strength * build * relax
        return mu, beta, rp

    def _block(self, start: int, size: int) -> np.ndarray:
        cfg, rng, fs = self.config, self._rng, self.config.sfreq
        n = len(cfg.channels)
        idx = np.arange(start, start + size)
        # 1/f background: sum of AR(1) processes x = a x + sqrt(1 - a^2) e, one per corner.
        white = rng.normal(size=(n, self._bg_a.size, size))
        bg = np.empty_like(white)
        for k, a in enumerate(self._bg_a):
            bg[:, k], zf = signal.lfilter(
                [np.sqrt(1 - a * a)], [1, -a], white[:, k], axis=-1, zi=self._bg_zi[:, k : k + 1]
            )
            self._bg_zi[:, k] = zf[:, 0]
        x = self._bg_mix @ (bg.sum(1) / np.sqrt(self._bg_a.size))
        # Rhythms with slow fluctuations and cue-locked modulations.
        fl_white = rng.normal(size=(6, size)) * np.sqrt(1 - self._fluct_a**2)
        fl, _ = signal.lfilter(
            [1.0], [1, -self._fluct_a], fl_white, axis=-1, zi=self._fluct_zi[:, None] * self._fluct_a
        )
        self._fluct_zi = fl[:, -1]
        gains = np.exp(cfg.fluctuation * fl - cfg.fluctuation**2 / 2)
        mu_m, beta_m, rp = self._modulations(idx)
        x += self._mu_mix @ (self._mu(rng.normal(size=(2, size))) * gains[0:2] * mu_m)
        x += self._beta_mix @ (self._beta(rng.normal(size=(2, size))) * gains[2:4] * beta_m)
        x += self._alpha_mix @ (self._alpha(rng.normal(size=(2, size))) * gains[4:6])
        x += self._rp_mix @ rp
        # Blinks: Poisson onsets in this block; waveforms run on into the next blocks.
        width = self._blink_shape.size
        blinks = np.zeros(size + width)
        blinks[:width] = self._blink_tail
        for onset in rng.integers(0, size, rng.poisson(cfg.blink_rate_hz * size / fs)):
            blinks[onset : onset + width] += self._blink_shape * rng.uniform(0.7, 1.3)
        self._blink_tail = blinks[size:].copy()
        x += self._blink_gain[:, None] * blinks[:size]
        x += self._line_gain[:, None] * np.sin(2 * np.pi * cfg.line_freq * idx / fs + self._line_phase[:, None])
        x += cfg.noise_uv * rng.normal(size=(n, size))
        if cfg.flat_channels:  # after every draw: the other channels are the same with or without
            x[[cfg.channels.index(c) for c in cfg.flat_channels]] = 0.0
        return x.T


def synthetic_stream_info(gen: SyntheticEEG, stream: str, dtype: str = "float32") -> StreamInfo:
    """The stream description of a synthetic source (microvolts)."""
    from adapters.sources.publisher import make_stream_info

    return make_stream_info(
        stream, gen.channels, gen.sfreq, dtype=dtype, units="uV",
        source=f"synthetic:seed={gen.seed}", subject=f"synthetic-{gen.seed}",
    )


def stream_synthetic(
    gen: SyntheticEEG,
    publisher: StreamPublisher,
    *,
    chunk: int = 16,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    max_samples: int | None = None,
    t_start: float | None = None,
    go_cues: bool = False,
) -> int:
    """Publish ``gen`` in real time with its cue markers until ``stop`` (blocking).

    Parameters
    ----------
    gen : SyntheticEEG
        The generator; streaming continues from its current position.
    publisher : adapters.sources.publisher.StreamPublisher
        Built with :func:`synthetic_stream_info`.
    chunk : int
        Samples per chunk.
    speed : float
        Pace factor; source timestamps advance by ``1/sfreq`` per sample whatever the speed.
    stop : threading.Event, optional
        Set it to end after the current chunk.
    max_samples : int, optional
        End after this many samples.
    t_start : float, optional
        Source timestamp (Unix s) of the first sample; now by default.
    go_cues : bool
        Also publish a ``"go"`` marker at every movement onset (cue + ``movement_delay_s``):
        the "move" command of the study's cued protocol, which ``decision.mode: cued`` answers
        (with ``service.cue_markers: [go]``).

    Returns
    -------
    int
        Samples published.

    Notes
    -----
    A ``"rest"`` marker opens every rest period and a ``"left"``/``"right"`` marker every cue,
    each published right after the chunk holding its sample, with ``seq`` = that sample and
    ``t`` = that sample's timestamp (the chunks' clock).
    """
    from adapters.sources.pacing import paced_publish

    go_after = round(gen.config.movement_delay_s * gen.sfreq) if go_cues else None

    def read(n: int) -> tuple[np.ndarray, list[Event]]:
        a = gen.position
        return gen.read(n), gen.schedule.events(a, a + n, go_after)

    stats = paced_publish(
        publisher, gen.sfreq, read, chunk=chunk, speed=speed, stop=stop,
        max_samples=max_samples, t_start=t_start,
    )
    return stats.samples


__all__ = [
    "EEGMMIDB_CHANNELS",
    "CueProtocol",
    "CueSchedule",
    "SyntheticConfig",
    "SyntheticEEG",
    "SyntheticError",
    "Trial",
    "electrode_positions",
    "gaussian_mixing",
    "stream_synthetic",
    "synthetic_stream_info",
]
