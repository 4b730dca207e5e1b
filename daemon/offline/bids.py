"""EEG-BIDS out (from an intentd recording directory) and back in, with ``mne-bids``.

:func:`export_bids` writes one recording as a BIDS run: the EEG as BrainVision (float32
microvolts, what ``mne-bids`` writes for data it converts), ``events.tsv`` from the markers,
``channels.tsv``, the ``eeg.json`` sidecar (sampling rate, line frequency) and, when the
recording holds motion capture, BIDS motion data (``motion/..._tracksys-intentd_motion.tsv``
with its ``channels.tsv`` and ``motion.json``; a ``LATENCY`` column gives each mocap sample's
time from the EEG's first sample, as mocap arrives at its own rate). :func:`load_bids` reads
runs back as :class:`~daemon.datasets.Recording`.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from daemon.datasets import (
    DataNotFoundError,
    FormatError,
    InvalidRequestError,
    Recording,
    recording_from_raw,
)

#: The EEG file format of exported runs (BIDS allows EDF, BDF, BrainVision, EEGLAB; EDF would
#: round samples to 16 bits, BrainVision keeps float32).
EEG_FORMAT = "BrainVision"
TRACKSYS = "intentd"


@dataclass(frozen=True)
class BidsExport:
    """What :func:`export_bids` wrote.

    Attributes
    ----------
    eeg : Path
        The EEG file (``.vhdr``).
    motion : Path or None
        The motion ``.tsv`` (None without motion capture).
    n_samples, n_events : int
    """

    eeg: Path
    motion: Path | None
    n_samples: int
    n_events: int


def _bids_path(root: Path, subject: str, session: str | None, task: str | None, run: int | None,
               datatype: str = "eeg"):
    from mne_bids import BIDSPath

    try:
        return BIDSPath(root=root, subject=subject, session=session, task=task, run=run,
                        datatype=datatype, suffix=datatype)
    except ValueError as exc:  # an entity with '-', '_' or '/' in it
        raise InvalidRequestError(f"invalid BIDS entity: {exc}") from None


def export_bids(
    recording: str | Path,
    root: str | Path,
    *,
    subject: str,
    task: str,
    session: str | None = None,
    run: int | None = None,
    line_freq: float = 50.0,
    overwrite: bool = False,
) -> BidsExport:
    """Write an intentd recording directory (``intentd record``) as one EEG-BIDS run.

    Parameters
    ----------
    recording : str | Path
        The recording directory.
    root : str | Path
        BIDS root (created if missing; ``dataset_description.json`` is written by mne-bids).
    subject, task : str
        BIDS ``sub-`` and ``task-`` labels (letters and digits).
    session : str, optional
        BIDS ``ses-`` label.
    run : int, optional
        BIDS ``run-`` index.
    line_freq : float
        Power-line frequency in Hz (``PowerLineFrequency`` of the sidecar: 50 in Europe, 60 in
        the Americas).
    overwrite : bool
        Replace an existing run.

    Returns
    -------
    BidsExport

    Raises
    ------
    FormatError
        Not a recording directory.
    InvalidRequestError
        Invalid BIDS labels, or the run exists and ``overwrite`` is False.
    """
    from mne_bids import write_raw_bids

    from daemon.offline.recorder import load_recording, to_mne

    src = Path(recording)
    rec = load_recording(src)
    meta = json.loads((src / "meta.json").read_text())
    raw = to_mne(rec)
    raw.info["line_freq"] = float(line_freq)
    start = _eeg_origin(src, rec.sfreq)
    if start is not None:
        raw.set_meas_date(_dt.datetime.fromtimestamp(start, _dt.timezone.utc))
    bp = _bids_path(Path(root), subject, session, task, run)
    try:
        write_raw_bids(raw, bp, format=EEG_FORMAT, allow_preload=True, overwrite=overwrite,
                       verbose="error")
    except FileExistsError as exc:
        raise InvalidRequestError(f"{bp.basename} exists in {root} (overwrite it with --overwrite)") from exc
    _describe_eeg(bp, meta)
    motion = _export_motion(src, bp, rec.sfreq, start, overwrite) if (src / "mocap.jsonl").exists() else None
    return BidsExport(bp.fpath, motion, rec.n_samples, len(rec.events))


def _eeg_origin(src: Path, sfreq: float) -> float | None:
    """Source time (Unix s) of the recording's first EEG sample, from the chunk timestamps."""
    f = src / "eeg_t0.f64"
    pairs = np.fromfile(f, "<f8") if f.exists() else np.zeros(0)
    if pairs.size < 2:
        return None
    return float(pairs[1] - pairs[0] / sfreq)


def _describe_eeg(bp, meta: dict) -> None:
    """Fill sidecar fields mne-bids cannot know: the reference and where the stream came from."""
    from mne_bids import update_sidecar_json

    sidecar = bp.copy().update(extension=".json")
    update_sidecar_json(sidecar, {
        "EEGReference": "n/a",  # unknown to the recorder: the amplifier's own
        "Manufacturer": "n/a",  # mne-bids names Brain Products for any BrainVision file
        "RecordingType": "continuous",
        "SoftwareFilters": "n/a",
        "TaskDescription": f"intentd recording of stream {meta.get('stream', '')!r} "
                           f"(source {meta.get('source', '') or 'unknown'})",
    }, verbose="error")


def _export_motion(src: Path, bp, sfreq: float, start: float | None, overwrite: bool) -> Path:
    from daemon.offline.recorder import load_mocap

    t, values = load_mocap(src)
    origin = t[0] if start is None else start
    mp = bp.copy().update(datatype="motion", suffix="motion", extension=".tsv", tracking_system=TRACKSYS)
    out = Path(mp.fpath)
    if out.exists() and not overwrite:
        raise InvalidRequestError(f"{out.name} exists (overwrite it with --overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    half = values.shape[1] // 2
    names, comps, points = ["latency"], ["n/a"], ["n/a"]
    for side, cols in (("left_hand", range(half)), ("right_hand", range(half, values.shape[1]))):
        for k, _ in enumerate(cols):
            comp = "xyz"[k] if half == 3 else "n/a"
            names.append(f"{side}_{comp if half == 3 else k + 1}")
            comps.append(comp)
            points.append(side)
    table = np.column_stack([t - origin, values])
    np.savetxt(out, table, delimiter="\t", fmt="%.9g")  # BIDS motion: no header row
    rows = ["name\tcomponent\ttype\ttracked_point\tunits"]
    rows += [f"{n}\t{c}\t{'LATENCY' if i == 0 else 'POS'}\t{p}\t{'s' if i == 0 else 'm'}"
             for i, (n, c, p) in enumerate(zip(names, comps, points, strict=True))]
    Path(mp.copy().update(suffix="channels").fpath).write_text("\n".join(rows) + "\n")
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    sidecar = {
        "TaskName": bp.task,
        "SamplingFrequency": round(1 / dt, 6) if dt > 0 else "n/a",
        "SamplingFrequencyEffective": round((len(t) - 1) / (t[-1] - t[0]), 6) if len(t) > 1 else "n/a",
        "TrackingSystemName": TRACKSYS,
        "MotionChannelCount": values.shape[1],
        "TrackedPointsCount": 2,
        "RecordingDuration": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "RecordingType": "continuous",
        "Description": "hand positions published on <prefix>/<stream>/mocap; the latency column "
                       f"is the time from the EEG's first sample (EEG at {sfreq:g} Hz)",
    }
    Path(mp.copy().update(extension=".json").fpath).write_text(json.dumps(sidecar, indent=2) + "\n")
    return out


def load_bids(
    root: str | Path,
    subject: str,
    *,
    session: str | None = None,
    task: str | None = None,
    mapping: Mapping[str, str] | None = None,
) -> list[Recording]:
    """Read every EEG run of a subject of a BIDS dataset (``mne_bids.read_raw_bids``).

    Parameters
    ----------
    root : str | Path
        BIDS root.
    subject : str
        ``sub-`` label.
    session, task : str, optional
        Restrict to this ``ses-`` / ``task-``.
    mapping : dict of str to str, optional
        ``trial_type`` -> label; default: every trial type as itself.

    Returns
    -------
    list of Recording
        One per run, in BIDS path order.

    Raises
    ------
    DataNotFoundError
        No root, or no EEG run matches.
    FormatError
        A run mne-bids cannot read.
    """
    from mne_bids import find_matching_paths, read_raw_bids

    root = Path(root)
    if not root.is_dir():
        raise DataNotFoundError(f"BIDS root {root} does not exist")
    paths = find_matching_paths(root, subjects=subject, sessions=session, tasks=task,
                                datatypes="eeg", suffixes="eeg",
                                extensions=[".vhdr", ".edf", ".bdf", ".set"])
    if not paths:
        raise DataNotFoundError(f"no EEG run of sub-{subject} in {root}"
                                + (f" (ses-{session})" if session else "") + (f" (task-{task})" if task else ""))
    out = []
    for bp in sorted(paths, key=lambda p: str(p.fpath)):
        try:
            raw = read_raw_bids(bp, verbose="error")
            raw.load_data(verbose="error")
        except Exception as exc:  # mne-bids raises many types (ValueError, RuntimeError, OSError...)
            raise FormatError(f"mne-bids cannot read {bp.basename}: {exc}") from exc
        labels = mapping if mapping is not None else {d: d for d in set(raw.annotations.description)}
        rec = recording_from_raw(raw, labels, bp.basename)
        out.append(Recording(rec.data, rec.sfreq, rec.channels, rec.events, f"sub-{subject}",
                             f"bids:{bp.basename}"))
    return out


__all__ = ["EEG_FORMAT", "BidsExport", "export_bids", "load_bids"]
