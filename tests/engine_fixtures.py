"""Real-data models shared by the engine and daemon tests (trained once per session)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from threadpoolctl import threadpool_limits

from daemon.config import EngineConfig, parse_config
from daemon.datasets import Recording, load_eegmmidb
from daemon.offline.fitting import LabelledData, TrainResult, fit_model
from daemon.offline.labelling import cue_labels


def labelled(rec: Recording) -> LabelledData:
    labels, trials = cue_labels(rec.n_samples, rec.events, rec.sfreq)
    return LabelledData(rec.data, rec.sfreq, rec.channels, labels, trials)


@lru_cache(maxsize=4)
def recording(data_path: Path, subject: int, run: int) -> Recording:
    return load_eegmmidb(subject, [run], data_path)[0]


def engine_config(**classifier) -> EngineConfig:
    return parse_config({"engine": {"features": {"train_stride": 16}, "classifier": classifier}}, {}).engine


@lru_cache(maxsize=4)
def trained(data_path: Path, kind: str = "svm") -> TrainResult:
    """A model of subject 1 trained on run 3 (stride 16: fast enough for tests)."""
    with threadpool_limits(1):
        return fit_model([labelled(recording(data_path, 1, 3))], engine_config(kind=kind, trees=30),
                         {"dataset": "eegmmidb", "subject": 1, "runs": [3]})
