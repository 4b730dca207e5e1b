"""Outputs of the plain engine (no potato, no re-centring), recorded once and kept as data.

``tests/test_adaptation.py`` checks that an engine with both switched off through config
still gives exactly these outputs. The recording is a model file (npz + JSON, never a pickle),
its input and the engine's probabilities and decisions. Re-record only when a change to the
plain path is meant to change its outputs, and say so in the commit:

    python -m tests.plain_engine_record
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from daemon.core.engine import StreamEngine
from daemon.core.model import Model, load_model, save_model

DATA = Path(__file__).resolve().parent / "data"
MODEL, OUTPUTS = DATA / "plain_engine_model.npz", DATA / "plain_engine_outputs.npz"
CHUNK = 40


def plain_input() -> np.ndarray:
    """2,600 samples of the tiny model's synthetic recording with one NaN (a gap restarts the window)."""
    from tests.tiny_model import synthetic

    x = synthetic(seed=3).data[:2600].copy()
    x[1500, 3] = np.nan
    return x


def run(engine: StreamEngine, x: np.ndarray, chunk: int = CHUNK) -> dict[str, np.ndarray]:
    """The engine's outputs on ``x`` fed in chunks, as plain arrays."""
    with threadpool_limits(1):
        res = [engine.process(x[i : i + chunk]) for i in range(0, len(x), chunk)]
    d = [o for r in res for o in r.decisions]
    return {
        "proba": np.concatenate([r.proba for r in res]),
        "label": np.array([str(o.label) for o in d]),
        "reason": np.array([str(o.reason) for o in d]),
        "votes": np.array([(o.votes_left, o.votes_right) for o in d], np.int64).reshape(-1, 2),
    }


def load() -> tuple[Model, np.ndarray, dict[str, np.ndarray]]:
    with np.load(OUTPUTS, allow_pickle=False) as f:
        recorded = {k: f[k] for k in f.files}
    return load_model(MODEL), recorded.pop("input"), recorded


def record() -> None:
    from tests.tiny_model import tiny_model

    DATA.mkdir(exist_ok=True)
    save_model(tiny_model(), MODEL)
    model, x = load_model(MODEL), plain_input()
    np.savez_compressed(OUTPUTS, input=x, **run(StreamEngine(model, 160.0), x))


if __name__ == "__main__":
    record()
    print(f"wrote {MODEL} and {OUTPUTS}")
