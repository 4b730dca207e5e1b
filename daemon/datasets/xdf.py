"""XDF (LabRecorder / Lab Streaming Layer) recordings as :class:`~daemon.datasets.Recording`.

Read with ``pyxdf`` using its clock synchronisation, clock-reset handling and dejittering. One
numeric stream becomes the EEG (by name or type, default: the only stream of type EEG); every
string stream becomes events through a mapping (marker text -> label).

Timing rules (documented in docs/formats.md):

- A regular stream (nominal rate > 0) keeps every sample at its nominal rate: in LSL the
  device clock defines the sample grid, host timestamps only place the markers. Segments that
  pyxdf splits at clock resets or gaps are joined back to back (every sample exactly once).
- An irregular stream (nominal rate 0), or any stream when ``resample=True``, is interpolated
  per segment onto a regular grid at the nominal rate (irregular: the effective rate rounded
  to 1 Hz, or ``sfreq``).
- A marker is placed at the EEG sample nearest its (synchronised) time, within the segment that
  covers it; markers outside every segment are dropped and reported in the notes.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from daemon.datasets.recording import (
    DataNotFoundError,
    Event,
    FormatError,
    InvalidRequestError,
    Recording,
)

#: Channel units (as LSL's meta-data spells them) -> factor to microvolts.
_TO_MICROVOLTS = {
    "microvolts": 1.0, "microvolt": 1.0, "uv": 1.0, "µv": 1.0,
    "millivolts": 1e3, "millivolt": 1e3, "mv": 1e3,
    "volts": 1e6, "volt": 1e6, "v": 1e6,
    "nanovolts": 1e-3, "nanovolt": 1e-3, "nv": 1e-3,
}


@dataclass(frozen=True)
class XdfStream:
    """What an XDF file says about one of its streams."""

    name: str
    type: str
    n_channels: int
    nominal_srate: float
    channel_format: str
    n_samples: int

    @property
    def is_marker(self) -> bool:
        return self.channel_format == "string"

    def describe(self) -> str:
        return f"{self.name!r} ({self.type or 'no type'}, {self.n_samples or 'no'} samples)"


@dataclass(frozen=True)
class XdfRecording:
    """A loaded XDF file: the EEG stream's recording and what loading had to say about it.

    Attributes
    ----------
    recording : Recording
    stream : XdfStream
        The stream read as EEG.
    notes : tuple of str
        One line per thing a user should know (resampling, joined segments, dropped markers,
        empty streams skipped).
    """

    recording: Recording
    stream: XdfStream
    notes: tuple[str, ...]


def _first(value, default=""):
    # pyxdf keeps every XML element as a list of its occurrences.
    if isinstance(value, list):
        return value[0] if value else default
    return default if value is None else value


def _summary(stream: dict) -> XdfStream:
    info = stream["info"]
    return XdfStream(
        name=str(_first(info.get("name"))),
        type=str(_first(info.get("type"))),
        n_channels=int(_first(info.get("channel_count"), 0)),
        nominal_srate=float(_first(info.get("nominal_srate"), 0.0)),
        channel_format=str(_first(info.get("channel_format"))),
        n_samples=len(stream["time_stamps"]),
    )


def _segments_filter(record: logging.LogRecord) -> bool:
    return "Segments and clock-segments differ" not in record.getMessage()


def _read(path: Path) -> tuple[list[dict], list[XdfStream]]:
    import pyxdf  # imported here: only XDF users need it

    if not path.is_file():
        raise DataNotFoundError(f"recording {path} does not exist")
    log = logging.getLogger("pyxdf.pyxdf")
    log.addFilter(_segments_filter)  # a joined segment is reported in the notes instead
    try:
        streams, _header = pyxdf.load_xdf(
            str(path), synchronize_clocks=True, handle_clock_resets=True, dejitter_timestamps=True
        )
    except Exception as exc:  # pyxdf raises bare Exception, struct.error, KeyError...
        raise FormatError(f"pyxdf cannot read {path}: {exc}") from exc
    finally:
        log.removeFilter(_segments_filter)
    return streams, [_summary(s) for s in streams]


def list_streams(path: str | Path) -> list[XdfStream]:
    """The streams of an XDF file, in file order.

    Raises
    ------
    DataNotFoundError, FormatError
    """
    return _read(Path(path))[1]


def _select(path: Path, summaries: list[XdfStream], stream: str | None) -> int:
    numeric = [i for i, s in enumerate(summaries) if not s.is_marker]
    empty = [s.name for s in summaries if s.n_samples == 0]
    listing = "; ".join(s.describe() for s in summaries) or "none"
    empty_note = f"; empty streams: {', '.join(map(repr, empty))}" if empty else ""
    if stream is None:
        found = [i for i in numeric if summaries[i].type.lower() == "eeg"]
        what = "of type EEG"
    else:
        found = [i for i in numeric if summaries[i].name == stream]
        if not found:
            found = [i for i in numeric if summaries[i].type.lower() == stream.lower()]
        what = f"named or of type {stream!r}"
    if len(found) != 1:
        many = "several numeric streams" if found else "no numeric stream"
        raise InvalidRequestError(
            f"{path.name}: {many} {what} (streams: {listing}{empty_note}); "
            "choose one by name or type (--xdf-stream)"
        )
    chosen = summaries[found[0]]
    if chosen.n_samples == 0:
        raise FormatError(
            f"{path.name}: stream {chosen.name!r} has no samples (empty streams: "
            f"{', '.join(map(repr, empty))})"
        )
    return found[0]


def _channels(stream: dict, n: int) -> tuple[list[str], np.ndarray, bool]:
    """Labels, per-channel factor to microvolts, and whether a unit had to be assumed."""
    desc = _first(stream["info"].get("desc"), None)
    chans = []
    try:
        chans = desc["channels"][0]["channel"] if isinstance(desc, dict) else []
    except (KeyError, IndexError, TypeError):
        chans = []
    labels = [str(_first(c.get("label"))).strip() for c in chans] if len(chans) == n else []
    if len(labels) != n or not all(labels) or len(set(labels)) != n:
        labels = [f"Ch{k + 1}" for k in range(n)]
    units = [str(_first(c.get("unit"))).strip().lower() for c in chans] if len(chans) == n else [""] * n
    factors = np.array([_TO_MICROVOLTS.get(u, 1.0) for u in units])
    assumed = any(u not in _TO_MICROVOLTS for u in units)
    return labels, factors, assumed


def _segments(info: dict, n: int) -> list[tuple[int, int]]:
    segs = [(int(a), int(b) + 1) for a, b in info.get("segments") or []]  # pyxdf: inclusive ends
    if not segs or segs[0][0] != 0 or segs[-1][1] != n:
        return [(0, n)]
    return segs


def _effective_rate(t: np.ndarray, segs) -> float:
    """Samples per second of clock time within the segments (pyxdf gives 0 for irregular streams)."""
    steps = sum(b - a - 1 for a, b in segs)
    span = sum(float(t[b - 1] - t[a]) for a, b in segs)
    return steps / span if span > 0 else 0.0


def _resample(x: np.ndarray, t: np.ndarray, segs, sfreq: float):
    """Linear interpolation of each segment onto a grid at ``sfreq`` starting at its first time."""
    parts, times, new_segs, pos = [], [], [], 0
    for a, b in segs:
        ts = t[a:b]
        m = int(np.floor((ts[-1] - ts[0]) * sfreq + 1e-9)) + 1
        grid = ts[0] + np.arange(m) / sfreq
        parts.append(np.column_stack([np.interp(grid, ts, x[a:b, j]) for j in range(x.shape[1])]))
        times.append(grid)
        new_segs.append((pos, pos + m))
        pos += m
    return np.concatenate(parts), np.concatenate(times), new_segs


def _place(t_marker: float, t: np.ndarray, segs, sfreq: float) -> int | None:
    """Index of the sample nearest ``t_marker`` in the segment covering it, else None."""
    for a, b in segs:
        ts = t[a:b]
        if ts[0] - 0.5 / sfreq <= t_marker < ts[-1] + 0.5 / sfreq:
            k = int(np.searchsorted(ts, t_marker))
            if k == len(ts) or (k > 0 and t_marker - ts[k - 1] <= ts[k] - t_marker):
                k -= 1
            return a + k
    return None


def read_xdf(
    path: str | Path,
    mapping: Mapping[str, str],
    *,
    stream: str | None = None,
    resample: bool = False,
    sfreq: float | None = None,
    subject: str = "",
) -> XdfRecording:
    """Load one numeric stream of an XDF file as EEG, its string streams as events.

    Parameters
    ----------
    path : str | Path
        The ``.xdf`` file.
    mapping : dict of str to str
        Marker text -> event label (markers not in it are ignored and counted in the notes).
    stream : str, optional
        Name or type of the EEG stream (a name match wins). Default: the only numeric stream
        of type EEG.
    resample : bool
        Interpolate a regular stream onto its nominal-rate grid from its timestamps instead of
        keeping its samples (for a device whose effective rate is not its nominal one).
    sfreq : float, optional
        Grid rate for an irregular stream (default: its effective rate rounded to 1 Hz).
    subject : str
        Subject identifier stored in the recording.

    Returns
    -------
    XdfRecording

    Raises
    ------
    DataNotFoundError
        The file does not exist.
    FormatError
        pyxdf cannot read it, or the chosen stream has no samples (the error names every
        empty stream).
    InvalidRequestError
        No stream, or several, match ``stream`` (the error lists the streams); a bad mapping.
    """
    path = Path(path)
    if not mapping or any(not str(v) for v in mapping.values()):
        raise InvalidRequestError("mapping must map marker texts to non-empty labels")
    if sfreq is not None and not (np.isfinite(sfreq) and sfreq > 0):
        raise InvalidRequestError(f"sfreq must be a positive number, got {sfreq}")
    streams, summaries = _read(path)
    idx = _select(path, summaries, stream)
    chosen, raw = summaries[idx], streams[idx]
    notes = []
    x = np.asarray(raw["time_series"], dtype=np.float64)
    t = np.asarray(raw["time_stamps"], dtype=np.float64)
    if x.ndim != 2 or x.shape[0] != t.shape[0]:
        raise FormatError(f"{path.name}: stream {chosen.name!r} has samples of shape {x.shape}")
    labels, factors, assumed = _channels(raw, x.shape[1])
    x = x * factors
    if assumed:
        notes.append(f"stream {chosen.name!r}: channel units missing or unknown, taken as microvolts")
    segs = _segments(raw["info"], len(t))
    effective = _effective_rate(t, segs)
    if chosen.nominal_srate > 0 and not resample:
        rate = chosen.nominal_srate
        if effective > 0 and abs(effective / rate - 1) > 0.01:
            notes.append(f"stream {chosen.name!r}: effective rate {effective:.2f} Hz, nominal "
                         f"{rate:g} Hz; samples kept at the nominal rate")
    else:
        rate = sfreq or chosen.nominal_srate or float(round(effective))
        if not rate > 0:
            raise FormatError(f"{path.name}: stream {chosen.name!r} has no rate to resample to; give sfreq")
        n_before = len(t)
        x, t, segs = _resample(x, t, segs, rate)
        notes.append(f"stream {chosen.name!r}: {n_before} samples resampled to {len(t)} at {rate:g} Hz")
    for (_, b), (a, _) in zip(segs[:-1], segs[1:], strict=True):
        notes.append(f"stream {chosen.name!r}: segments joined at sample {a} "
                     f"({t[a] - t[b - 1]:+.3f} s between samples {b - 1} and {a}: clock reset or gap)")

    onsets: list[tuple[int, str]] = []
    unmapped: dict[str, int] = {}
    outside = 0
    for s_idx, summ in enumerate(summaries):
        if not summ.is_marker or s_idx == idx:
            continue
        if summ.n_samples == 0:
            notes.append(f"marker stream {summ.name!r} is empty")
            continue
        for value, tm in zip(streams[s_idx]["time_series"], streams[s_idx]["time_stamps"], strict=True):
            text = str(value[0]) if len(value) else ""
            if text not in mapping:
                unmapped[text] = unmapped.get(text, 0) + 1
                continue
            on = _place(float(tm), t, segs, rate)
            if on is None:
                outside += 1
            else:
                onsets.append((on, str(mapping[text])))
    onsets.sort()
    # XDF markers are instants: an event lasts until the next mapped marker (the last: to the end).
    ends = [o for o, _ in onsets[1:]] + [len(t)] * bool(onsets)
    events = [Event(on, end - on, lab) for (on, lab), end in zip(onsets, ends, strict=True)]
    if unmapped:
        shown = ", ".join(f"{k[:30]!r} x{v}" for k, v in list(unmapped.items())[:5])
        notes.append(f"{sum(unmapped.values())} markers not in the mapping ignored ({shown}"
                     f"{', ...' if len(unmapped) > 5 else ''})")
    if outside:
        notes.append(f"{outside} mapped markers outside the EEG stream's samples dropped")
    others = [s.name for i, s in enumerate(summaries) if i != idx and s.n_samples == 0 and not s.is_marker]
    if others:
        notes.append(f"empty streams skipped: {', '.join(map(repr, others))}")
    rec = Recording(x, rate, labels, events, subject, f"xdf:{path.name}:{chosen.name}")
    return XdfRecording(rec, chosen, tuple(notes))


def load_xdf(path: str | Path, mapping: Mapping[str, str], **kwargs) -> Recording:
    """:func:`read_xdf` without the notes (same parameters)."""
    return read_xdf(path, mapping, **kwargs).recording


__all__ = ["XdfRecording", "XdfStream", "list_streams", "load_xdf", "read_xdf"]
