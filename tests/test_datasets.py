"""daemon.datasets on the real EEGMMIDB files in ../shared/data (skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daemon.datasets import (
    DataNotFoundError,
    DatasetError,
    Event,
    FormatError,
    InvalidRequestError,
    Recording,
    concatenate,
    load_eegmmidb,
    load_file,
    load_npz,
    save_npz,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
S001R03 = DATA / "MNE-eegbci-data/files/eegmmidb/1.0.0/S001/S001R03.edf"
needs_data = pytest.mark.skipif(not S001R03.is_file(), reason="../shared/data (EEGMMIDB) absent")


@needs_data
@pytest.mark.realdata
def test_s001r03_events_match_annotations() -> None:
    (rec,) = load_eegmmidb(1, [3], DATA)
    # Independent reading of the EDF+ annotations with pyedflib-free MNE calls.
    import mne

    raw = mne.io.read_raw_edf(S001R03, preload=False, verbose="error")
    ann = raw.annotations
    assert rec.sfreq == 160.0
    assert rec.n_samples == raw.n_times == 20000
    assert rec.n_channels == 64
    assert rec.channels[:3] == ["FC5", "FC3", "FC1"] and "C3" in rec.channels and "Cz" in rec.channels
    assert len(rec.events) == len(ann) == 30
    names = {"T0": "rest", "T1": "left", "T2": "right"}
    for ev, onset, dur, desc in zip(rec.events, ann.onset, ann.duration, ann.description, strict=True):
        assert ev.label == names[desc]
        assert ev.onset == round(onset * 160.0)
        assert ev.duration == round(dur * 160.0)
    # Known start of S001R03: rest at 0 s, then T2 (right) at 4.2 s, T0, T1 (left) at 12.5 s.
    assert [(e.onset, e.label) for e in rec.events[:4]] == [
        (0, "rest"), (672, "right"), (1328, "rest"), (2000, "left"),
    ]
    assert sum(e.label == "left" for e in rec.events) + sum(e.label == "right" for e in rec.events) == 15
    # Microvolts: raw EEG of this run has an RMS of tens of uV, not 1e-5.
    assert 10.0 < float(np.std(rec.data)) < 500.0
    np.testing.assert_allclose(rec.data, raw.get_data().T * 1e6)
    assert rec.subject == "S001" and rec.source == "eegmmidb:S001R03"


@needs_data
@pytest.mark.realdata
def test_several_runs_and_load_file_and_npz_roundtrip(tmp_path: Path) -> None:
    recs = load_eegmmidb(1, [3, 4], DATA)
    assert [r.source for r in recs] == ["eegmmidb:S001R03", "eegmmidb:S001R04"]
    generic = load_file(S001R03, {"T1": "left", "T2": "right"}, subject="S001")
    assert [e.label for e in generic.events] == [
        e.label for e in recs[0].events if e.label != "rest"
    ]
    assert generic.channels[0] == "Fc5."  # load_file keeps the file's names
    np.testing.assert_array_equal(generic.data, recs[0].data)

    out = save_npz(recs[0], tmp_path / "s1r3")
    assert out.suffix == ".npz"
    back = load_npz(out)
    np.testing.assert_array_equal(back.data, recs[0].data)
    assert back.events == recs[0].events
    assert (back.channels, back.sfreq, back.subject, back.source) == (
        recs[0].channels, 160.0, "S001", "eegmmidb:S001R03",
    )


def test_missing_data_gives_clear_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match="does not exist"):
        load_eegmmidb(1, [3], tmp_path / "nowhere")
    with pytest.raises(DataNotFoundError, match="subject 7 run 3 not found"):
        load_eegmmidb(7, [3], tmp_path)
    with pytest.raises(InvalidRequestError, match=r"runs \[5\] have no left/right"):
        load_eegmmidb(1, [3, 5], tmp_path)
    with pytest.raises(InvalidRequestError, match="1-109"):
        load_eegmmidb(0, [3], tmp_path)
    with pytest.raises(InvalidRequestError, match="no runs"):
        load_eegmmidb(1, [], tmp_path)
    with pytest.raises(DataNotFoundError):
        load_file(tmp_path / "x.edf", {"T1": "left"})
    with pytest.raises(DataNotFoundError):
        load_npz(tmp_path / "x.npz")
    # All of them are DatasetErrors, and missing files are also FileNotFoundError.
    with pytest.raises(FileNotFoundError):
        load_eegmmidb(1, [3], tmp_path / "nowhere")
    with pytest.raises(DatasetError):
        load_eegmmidb(1, [1], tmp_path)


def test_bad_files_are_refused(tmp_path: Path) -> None:
    junk = tmp_path / "junk.edf"
    junk.write_bytes(b"not an edf at all")
    with pytest.raises(FormatError, match="MNE cannot read"):
        load_file(junk, {"T1": "left"})
    # An npz that is not ours, and one that would need pickle.
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(FormatError):
        load_npz(tmp_path / "other.npz")
    np.savez(tmp_path / "pickled.npz", meta=np.array([{"a": 1}], dtype=object), data=np.zeros((2, 2)))
    with pytest.raises(FormatError):
        load_npz(tmp_path / "pickled.npz")


def test_recording_validation_and_crop() -> None:
    rec = Recording(np.zeros((100, 2)), 100.0, ["C3", "C4"], [Event(50, 20, "left"), Event(10, 5, "rest")])
    assert [e.onset for e in rec.events] == [10, 50]
    part = rec.crop(40, 60)
    assert part.n_samples == 20 and part.events == [Event(10, 10, "left")]
    with pytest.raises(FormatError):
        Recording(np.zeros((10, 2)), 100.0, ["C3"])
    with pytest.raises(FormatError):
        Recording(np.zeros((10, 2)), 100.0, ["C3", "C3"])
    with pytest.raises(FormatError):
        Recording(np.zeros((10, 1)), 100.0, ["C3"], [Event(10, 1, "left")])
    with pytest.raises(ValueError):
        Event(-1, 0, "left")
    with pytest.raises(InvalidRequestError):
        rec.crop(60, 60)


def test_concatenate_shifts_events_and_refuses_mismatches() -> None:
    a = Recording(np.zeros((10, 2)), 100.0, ["C3", "C4"], [Event(2, 3, "left")], "S1", "a")
    b = Recording(np.ones((5, 2)), 100.0, ["C3", "C4"], [Event(1, 2, "right")], "S1", "b")
    ab = concatenate([a, b])
    assert ab.n_samples == 15 and ab.events == [Event(2, 3, "left"), Event(11, 2, "right")]
    assert (ab.subject, ab.source) == ("S1", "a+b")
    with pytest.raises(InvalidRequestError, match="differ"):
        concatenate([a, Recording(np.zeros((5, 2)), 160.0, ["C3", "C4"])])
    with pytest.raises(InvalidRequestError):
        concatenate([])
