"""Lab Streaming Layer -> Zenoh: any LSL EEG outlet (and optionally a marker outlet) as a stream.

Channel names, units and the nominal rate come from the LSL stream description (XML
``desc/channels/channel/{label,unit,type}``). Timestamps: LSL gives each sample a time on the
sending host's ``local_clock``; the inlets correct them to this host's LSL clock
(``proc_clocksync``, plus ``proc_dejitter`` for the regular EEG stream), and one offset measured
at start maps that clock to Unix time. EEG chunks and markers use the same mapping, so a
marker's ``t`` and ``seq`` line up with the EEG samples.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pylsl
import zenoh
from pylsl.util import LostError as LslLostError
from pylsl.util import TimeoutError as LslTimeoutError

from adapters.sources.bridge import Poll, run_bridge
from adapters.sources.publisher import BridgeStats, SourceError, StreamPublisher, make_stream_info
from daemon.wire import StreamInfo

log = logging.getLogger(__name__)

#: LSL unit strings (XDF conventions and common variants) -> factor to microvolts.
UNIT_TO_UV: dict[str, float] = {
    "microvolts": 1.0, "microvolt": 1.0, "uv": 1.0, "µv": 1.0, "μv": 1.0,
    "millivolts": 1e3, "millivolt": 1e3, "mv": 1e3,
    "volts": 1e6, "volt": 1e6, "v": 1e6,
    "nanovolts": 1e-3, "nv": 1e-3,
}

_EEG_FLAGS = pylsl.proc_clocksync | pylsl.proc_dejitter | pylsl.proc_monotonize
_MARKER_FLAGS = pylsl.proc_clocksync | pylsl.proc_monotonize


@dataclass(frozen=True)
class LslChannels:
    """What the bridge takes from an LSL description: columns kept, names, unit factors."""

    columns: list[int]
    names: list[str]
    to_uv: np.ndarray
    sfreq: float


def resolve_stream(
    *, name: str | None = None, type: str | None = "EEG", source_id: str | None = None, timeout: float = 5.0
) -> pylsl.StreamInfo:
    """Find one LSL stream by source_id, else name, else type.

    Raises
    ------
    SourceError
        No such stream within ``timeout`` seconds.
    """
    prop, value = (
        ("source_id", source_id) if source_id else ("name", name) if name else ("type", type)
    )
    if not value:
        raise SourceError("give an LSL stream name, type or source_id")
    found = pylsl.resolve_byprop(prop, value, 1, timeout)
    if not found:
        raise SourceError(f"no LSL stream with {prop}={value!r} found within {timeout:g} s")
    return found[0]


def parse_channels(info: pylsl.StreamInfo) -> LslChannels:
    """Channel names, unit factors and rate from a full LSL description (``inlet.info()``).

    Channels whose ``type`` is given and is not EEG (AUX, triggers, accelerometers) are left out
    when the description marks at least one channel as EEG. Missing labels get ``Ch<i>``.

    Raises
    ------
    SourceError
        Irregular rate, string samples, or duplicate channel names.
    """
    sfreq = float(info.nominal_srate())
    if sfreq <= 0:
        raise SourceError(f"LSL stream {info.name()!r} has an irregular rate; EEG needs a nominal rate")
    if info.channel_format() == pylsl.cf_string:
        raise SourceError(f"LSL stream {info.name()!r} carries strings, not EEG samples")
    n = info.channel_count()
    labels, units, types = [""] * n, [""] * n, [""] * n
    ch = info.desc().child("channels").child("channel")
    i = 0
    while not ch.empty() and i < n:
        labels[i] = ch.child_value("label").strip()
        units[i] = ch.child_value("unit").strip()
        types[i] = ch.child_value("type").strip()
        ch, i = ch.next_sibling("channel"), i + 1
    if i and i != n:
        log.warning("LSL stream %r describes %d of its %d channels", info.name(), i, n)
    columns = list(range(n))
    if any(t.lower() == "eeg" for t in types):
        columns = [k for k in columns if types[k].lower() in ("eeg", "")]
    names = [labels[k] or f"Ch{k + 1}" for k in columns]
    if any(not labels[k] for k in columns):
        log.warning("LSL stream %r has unlabelled channels, named Ch<i>", info.name())
    if len(set(names)) != len(names):
        raise SourceError(f"LSL stream {info.name()!r} has duplicate channel labels {names}")
    factors = []
    for k in columns:
        unit = units[k].lower()
        if unit and unit not in UNIT_TO_UV:
            log.warning("channel %s: unknown unit %r, taken as microvolts", names[len(factors)], units[k])
        factors.append(UNIT_TO_UV.get(unit, 1.0))
    return LslChannels(columns, names, np.array(factors), sfreq)


def lsl_stream_info(channels: LslChannels, stream: str, info: pylsl.StreamInfo, subject: str = "") -> StreamInfo:
    """The wire description of a bridged LSL stream (float32 microvolts)."""
    return make_stream_info(
        stream, channels.names, channels.sfreq, dtype="float32", units="uV",
        source=f"lsl:{info.name()}:{info.source_id()}", subject=subject,
    )


def run_lsl_bridge(
    session: zenoh.Session,
    prefix: str,
    stream: str,
    eeg: pylsl.StreamInfo,
    markers: pylsl.StreamInfo | None = None,
    *,
    chunk: int = 16,
    duration: float | None = None,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
    marker_map: Mapping[str, str] | None = None,
    subject: str = "",
    poll_s: float = 0.002,
    open_timeout: float = 10.0,
    on_publisher: Callable[[StreamPublisher], None] | None = None,
) -> BridgeStats:
    """Bridge an LSL EEG stream (and marker stream) to Zenoh until ``stop`` or ``duration``.

    Parameters
    ----------
    session : zenoh.Session
        Open session (kept open).
    prefix, stream : str
        Keys ``<prefix>/<stream>/{info,eeg,markers}``.
    eeg : pylsl.StreamInfo
        The EEG stream, e.g. from :func:`resolve_stream`.
    markers : pylsl.StreamInfo, optional
        A string marker stream; each sample's first value is the label.
    chunk : int
        Samples per published chunk (LSL pulls are re-chunked; the rest is flushed at the end).
    duration : float, optional
        Seconds to run; forever (until ``stop``) by default.
    stop : threading.Event, optional
        Set it to end the bridge.
    ready : threading.Event, optional
        Set once the inlets are open and the publisher is declared.
    marker_map : dict, optional
        LSL marker string -> label (e.g. ``{"1": "left"}``); unmapped strings pass unchanged.
    subject : str
        Subject field of the description.
    poll_s : float
        Sleep between pulls when nothing arrived (bounds the added latency).
    open_timeout : float
        Seconds allowed to fetch the full description and open the inlets.
    on_publisher : callable, optional
        Called with the publisher once declared (tests, status displays).

    Returns
    -------
    BridgeStats

    Raises
    ------
    SourceError
        The LSL stream cannot be opened or is not EEG.
    """
    try:
        inlet = pylsl.StreamInlet(eeg, max_buflen=60, processing_flags=_EEG_FLAGS)
        full = inlet.info(timeout=open_timeout)
        channels = parse_channels(full)
        inlet.open_stream(timeout=open_timeout)
        marker_inlet = None
        if markers is not None:
            if markers.channel_format() != pylsl.cf_string:
                raise SourceError(f"LSL marker stream {markers.name()!r} must carry strings")
            marker_inlet = pylsl.StreamInlet(markers, max_buflen=60, processing_flags=_MARKER_FLAGS)
            marker_inlet.open_stream(timeout=open_timeout)
    except (LslTimeoutError, LslLostError) as exc:
        raise SourceError(f"LSL stream {eeg.name()!r} did not answer within {open_timeout:g} s") from exc
    # One offset maps the (clock-synchronised) LSL clock to Unix time for chunks and markers.
    offset = time.time() - pylsl.local_clock()
    mapping = dict(marker_map or {})
    last: tuple[int, float] | None = None  # (index, LSL time) of the newest EEG sample

    def read(first: int) -> Poll | None:
        nonlocal last
        data, ts = inlet.pull_chunk(timeout=0.0, max_samples=4096, as_numpy=True)
        if not len(ts):
            return None
        last = (first + len(ts) - 1, float(ts[-1]))
        samples = np.asarray(data, dtype=np.float64)[:, channels.columns] * channels.to_uv
        return samples, np.asarray(ts) + offset

    def pull_markers(publisher: StreamPublisher) -> int:
        if marker_inlet is None:
            return 0
        sent = 0
        labels, mts = marker_inlet.pull_chunk(timeout=0.0)
        for value, t in zip(labels, mts, strict=True):
            label = mapping.get(str(value[0]), str(value[0]))
            seq = None
            if last is not None:  # sample index at the marker's time, on the EEG's grid
                seq = max(0, last[0] + round((t - last[1]) * channels.sfreq))
            try:
                publisher.marker(label, t + offset, seq)
                sent += 1
            except SourceError as exc:
                log.warning("LSL marker %r dropped: %s", value[0], exc)
        return sent

    try:
        # LSL pulls are capped at 4096 samples, so after data poll again at once.
        return run_bridge(
            session, prefix, lsl_stream_info(channels, stream, full, subject), read,
            chunk=chunk, poll_s=poll_s, sleep_after_data=False, duration=duration, stop=stop,
            ready=ready, on_start=on_publisher, after_read=pull_markers,
        )
    finally:
        inlet.close_stream()
        if marker_inlet is not None:
            marker_inlet.close_stream()
