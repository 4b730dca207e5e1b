"""EEG recordings for training, evaluation and replay: EEGMMIDB runs, any MNE-readable file, XDF, npz.

Pure data handling (MNE + numpy), no bus. Every loader returns :class:`Recording` objects whose
samples are float64 microvolts in (n_samples, n_channels) layout and whose events carry the
labels the rest of intentd understands (``"left"``, ``"right"``, ``"rest"``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from daemon.datasets.recording import (
    LABELS,
    DataNotFoundError,
    DatasetError,
    Event,
    FormatError,
    InvalidRequestError,
    Recording,
)
from daemon.datasets.xdf import read_xdf
from daemon.wire import StreamInfo

__all__ = ["LABELS", "DataNotFoundError", "DatasetError", "Event", "FormatError", "InvalidRequestError", "Recording",
           "concatenate", "eegmmidb_path", "eegmmidb_subjects", "load_eegmmidb", "load_file", "load_npz",
           "recording_description", "recording_from_raw", "save_npz"]

#: EEGMMIDB runs whose T1/T2 mean left fist / right fist (executed: 3, 7, 11; imagined: 4, 8, 12).
EEGMMIDB_LR_RUNS = frozenset({3, 4, 7, 8, 11, 12})
EEGMMIDB_MAPPING = {"T0": "rest", "T1": "left", "T2": "right"}
EEGMMIDB_SUBJECTS = range(1, 110)
_EEGMMIDB_DIR = Path("MNE-eegbci-data", "files", "eegmmidb", "1.0.0")
_NPZ_FORMAT = "intentd.recording.v1"


def eegmmidb_path(data_path: str | Path, subject: int, run: int) -> Path:
    """Path of ``SxxxRyy.edf`` in MNE's eegbci layout under ``data_path``.

    Parameters
    ----------
    data_path : str | Path
        Directory holding ``MNE-eegbci-data`` (what ``mne.datasets.eegbci.load_data`` calls
        ``path``).
    subject, run : int
        Subject 1-109, run 1-14.
    """
    return Path(data_path) / _EEGMMIDB_DIR / f"S{subject:03d}" / f"S{subject:03d}R{run:02d}.edf"


def eegmmidb_subjects(data_path: str | Path, runs: Iterable[int]) -> list[int]:
    """EEGMMIDB subjects (ascending) whose files of every run in ``runs`` are under ``data_path``."""
    runs = list(runs)
    return [s for s in EEGMMIDB_SUBJECTS if runs and all(eegmmidb_path(data_path, s, r).is_file() for r in runs)]


def load_eegmmidb(
    subject: int, runs: Iterable[int], data_path: str | Path
) -> list[Recording]:
    """Load left/right-fist runs of the PhysioNet EEG Motor Movement/Imagery Database.

    Never downloads: the files must already be under ``data_path`` (MNE's eegbci layout).
    Annotations map T0 -> ``"rest"``, T1 -> ``"left"``, T2 -> ``"right"``, which is only true for
    runs 3, 4, 7, 8, 11 and 12; other runs are refused. Channel names are standardised to
    10-10 (``"Fc5."`` -> ``"FC5"``).

    Parameters
    ----------
    subject : int
        Subject number, 1-109.
    runs : iterable of int
        Runs among 3, 4, 7, 8, 11, 12.
    data_path : str | Path
        Directory holding ``MNE-eegbci-data``.

    Returns
    -------
    list of Recording
        One recording per run, in the order of ``runs``.

    Raises
    ------
    InvalidRequestError
        Subject out of range, no runs, or a run without a left/right task.
    DataNotFoundError
        ``data_path`` or a run's file is missing.
    """
    runs = list(runs)
    if isinstance(subject, bool) or not isinstance(subject, (int, np.integer)) or subject not in EEGMMIDB_SUBJECTS:
        raise InvalidRequestError(f"EEGMMIDB subject must be an integer 1-109, got {subject!r}")
    if not runs:
        raise InvalidRequestError("no runs requested")
    bad = [r for r in runs if r not in EEGMMIDB_LR_RUNS]
    if bad:
        raise InvalidRequestError(
            f"EEGMMIDB runs {bad} have no left/right-fist task (T1/T2 mean both fists / both feet "
            f"or there are no tasks); use runs {sorted(EEGMMIDB_LR_RUNS)}"
        )
    root = Path(data_path)
    if not root.is_dir():
        raise DataNotFoundError(f"EEGMMIDB data directory {root} does not exist")
    out = []
    for run in runs:
        path = eegmmidb_path(root, subject, run)
        if not path.is_file():
            raise DataNotFoundError(
                f"EEGMMIDB subject {subject} run {run} not found: {path} is missing (download it "
                f"with mne.datasets.eegbci.load_data({subject}, [{run}], path={str(root)!r}))"
            )
        rec = _read_mne(path, EEGMMIDB_MAPPING, standardize=True)
        out.append(
            Recording(
                rec.data,
                rec.sfreq,
                rec.channels,
                rec.events,
                subject=f"S{subject:03d}",
                source=f"eegmmidb:S{subject:03d}R{run:02d}",
            )
        )
    return out


def load_file(
    path: str | Path,
    mapping: Mapping[str, str],
    *,
    subject: str = "",
    xdf_stream: str | None = None,
    xdf_resample: bool = False,
    on_note: Callable[[str], None] | None = None,
) -> Recording:
    """Load the EEG channels of any file MNE reads (EDF, BDF, FIF, BrainVision, ...) or of an XDF file.

    Parameters
    ----------
    path : str | Path
        The file; ``.xdf`` files are read by :func:`daemon.datasets.xdf.read_xdf`.
    mapping : dict of str to str
        Annotation description (XDF: marker text) -> event label, e.g.
        ``{"T1": "left", "T2": "right"}``. Annotations whose description is not in the mapping
        are ignored.
    subject : str
        Subject identifier stored in the recording.
    xdf_stream : str, optional
        XDF only: name or type of the EEG stream (default: the only stream of type EEG).
    xdf_resample : bool
        XDF only: resample a regular stream onto its nominal-rate grid from its timestamps.
    on_note : callable, optional
        Called with each line XDF loading has to report (segments joined, markers dropped...).

    Returns
    -------
    Recording

    Raises
    ------
    DataNotFoundError
        The file does not exist.
    FormatError
        MNE cannot read it, or it has no EEG channel.
    InvalidRequestError
        An empty mapping or an empty label in it.
    """
    path = Path(path)
    if not mapping or any(not str(v) for v in mapping.values()):
        raise InvalidRequestError("mapping must map annotation descriptions to non-empty labels")
    if path.suffix.lower() == ".xdf":
        loaded = read_xdf(path, mapping, stream=xdf_stream, resample=xdf_resample, subject=subject)
        for note in loaded.notes if on_note else ():
            on_note(note)
        return loaded.recording
    if not path.is_file():
        raise DataNotFoundError(f"recording {path} does not exist")
    rec = _read_mne(path, dict(mapping), standardize=False)
    return Recording(rec.data, rec.sfreq, rec.channels, rec.events, subject, f"file:{path.name}")


def _read_mne(path: Path, mapping: dict[str, str], *, standardize: bool) -> Recording:
    import mne  # imported here: loading MNE takes a second and most callers never need it

    try:
        raw = mne.io.read_raw(path, preload=True, verbose="error")
    except Exception as exc:  # MNE raises many types (ValueError, OSError, RuntimeError...)
        raise FormatError(f"MNE cannot read {path}: {exc}") from exc
    if standardize:
        mne.datasets.eegbci.standardize(raw)
    return recording_from_raw(raw, mapping, str(path))


def recording_from_raw(raw, mapping: Mapping[str, str], name: str = "raw") -> Recording:
    """The EEG channels of an ``mne.io.Raw`` (microvolts) with its mapped annotations as events.

    Parameters
    ----------
    raw : mne.io.BaseRaw
        Preloaded raw data.
    mapping : dict of str to str
        Annotation description -> event label; other annotations are ignored.
    name : str
        What the raw came from, for error messages.

    Raises
    ------
    FormatError
        No EEG channel.
    """
    import mne

    picks = mne.pick_types(raw.info, eeg=True, exclude=[])
    if len(picks) == 0:
        raise FormatError(f"{name} has no EEG channel")
    channels = [raw.ch_names[i] for i in picks]
    data = raw.get_data(picks=picks, units="uV").T
    ann = raw.annotations
    # time_as_index with the annotations' origin handles files whose first sample is not t=0.
    onsets = raw.time_as_index(ann.onset, use_rounding=True, origin=ann.orig_time)
    events = [
        Event(int(on), int(round(dur * raw.info["sfreq"])), mapping[desc])
        for on, dur, desc in zip(onsets, ann.duration, ann.description, strict=True)
        if desc in mapping and 0 <= on < data.shape[0]
    ]
    return Recording(data, raw.info["sfreq"], channels, events)


def save_npz(recording: Recording, path: str | Path) -> Path:
    """Write a recording as ``.npz``: plain arrays plus JSON metadata, loadable without pickle.

    Parameters
    ----------
    recording : Recording
    path : str | Path
        Destination; numpy appends ``.npz`` when missing.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    meta = {
        "format": _NPZ_FORMAT,
        "sfreq": recording.sfreq,
        "channels": recording.channels,
        "labels": [e.label for e in recording.events],
        "subject": recording.subject,
        "source": recording.source,
    }
    np.savez(
        path,
        data=recording.data,
        event_onset=np.array([e.onset for e in recording.events], dtype=np.int64),
        event_duration=np.array([e.duration for e in recording.events], dtype=np.int64),
        meta=np.array(json.dumps(meta)),
    )
    return path


def load_npz(path: str | Path) -> Recording:
    """Read a recording written by :func:`save_npz` (never unpickles).

    Raises
    ------
    DataNotFoundError
        The file does not exist.
    FormatError
        Not a recording file, or inconsistent content.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"recording {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            data = np.array(z["data"], dtype=np.float64)
            onsets = z["event_onset"].astype(np.int64).tolist()
            durations = z["event_duration"].astype(np.int64).tolist()
    except (OSError, KeyError, ValueError) as exc:
        raise FormatError(f"{path} is not an intentd recording: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != _NPZ_FORMAT:
        raise FormatError(f"{path}: unknown format {meta.get('format') if isinstance(meta, dict) else meta!r}")
    labels: Sequence[str] = meta.get("labels", [])
    if not len(labels) == len(onsets) == len(durations):
        raise FormatError(f"{path}: event arrays of different lengths")
    try:
        events = [Event(o, d, str(lab)) for o, d, lab in zip(onsets, durations, labels, strict=True)]
    except ValueError as exc:
        raise FormatError(f"{path}: {exc}") from exc
    return Recording(
        data,
        float(meta["sfreq"]),
        [str(c) for c in meta["channels"]],
        events,
        str(meta.get("subject", "")),
        str(meta.get("source", "")),
    )


def concatenate(recordings: Sequence[Recording]) -> Recording:
    """Join recordings of the same channels and rate end to end (events shifted accordingly).

    Raises
    ------
    InvalidRequestError
        No recordings, or recordings whose channels or rates differ.
    """
    if not recordings:
        raise InvalidRequestError("nothing to concatenate")
    first = recordings[0]
    events: list[Event] = []
    offset = 0
    for rec in recordings:
        if rec.channels != first.channels or rec.sfreq != first.sfreq:
            raise InvalidRequestError(
                f"cannot concatenate {rec.source or 'a recording'}: channels or rate differ from "
                f"{first.source or 'the first recording'}"
            )
        events += [Event(e.onset + offset, e.duration, e.label) for e in rec.events]
        offset += rec.n_samples
    return Recording(
        np.concatenate([r.data for r in recordings]),
        first.sfreq,
        first.channels,
        events,
        first.subject if all(r.subject == first.subject for r in recordings) else "",
        "+".join(r.source for r in recordings),
    )


__all__ = [
    "EEGMMIDB_LR_RUNS",
    "EEGMMIDB_MAPPING",
    "LABELS",
    "DataNotFoundError",
    "DatasetError",
    "Event",
    "FormatError",
    "InvalidRequestError",
    "Recording",
    "concatenate",
    "eegmmidb_path",
    "eegmmidb_subjects",
    "load_eegmmidb",
    "load_file",
    "load_npz",
    "recording_from_raw",
    "save_npz",
]


def recording_description(recording: Recording, stream: str, dtype: str = "float32") -> StreamInfo:
    """The stream description of a recording streamed in microvolts at its own rate (what a
    replay source publishes for it; raises ValueError for an invalid stream name)."""
    from daemon.wire.describe import describe_stream

    return describe_stream(
        stream, recording.channels, recording.sfreq, dtype=dtype, units="uV",
        source=f"replay:{recording.source}" if recording.source else "replay",
        subject=recording.subject,
    )
