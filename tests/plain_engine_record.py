"""Outputs of the plain engine (no potato, no re-centring), recorded once and kept as data.

``tests/test_adaptation.py`` checks that an engine with both switched off through config
still gives exactly these outputs. The recording is a model file (npz + JSON, never a pickle),
its input and the engine's probabilities and decisions; one recording of a one-branch model and
one of a two-branch rest model. Re-record only when a change to the plain path is meant to
change its outputs, and say so in the commit:

    python -m tests.plain_engine_record [--two-branch]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from daemon.core.engine import StreamEngine
from daemon.core.model import Model, load_model, save_model

DATA = Path(__file__).resolve().parent / "data"
MODEL, OUTPUTS = DATA / "plain_engine_model.npz", DATA / "plain_engine_outputs.npz"
# A two-branch model (a rest stage with a window of its own, as default training often picks).
REST_MODEL, REST_OUTPUTS = DATA / "plain_engine_rest_window_model.npz", DATA / "plain_engine_rest_window_outputs.npz"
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
        **({"p_rest": np.concatenate([r.p_rest for r in res])} if engine.has_rest else {}),
    }


def rest_input() -> np.ndarray:
    """Four rest-then-trial cycles of the rest stage's synthetic recording with a NaN gap."""
    from tests.test_rest_stage import rest_recording

    x = rest_recording(n_trials=4, seed=5).data.copy()
    x[2000:2003, 1] = np.nan
    return x


def load(two_branch: bool = False) -> tuple[Model, np.ndarray, dict[str, np.ndarray]]:
    """The recorded model, input and outputs: the one-branch tiny model, or the two-branch
    (``features.rest_window``) rest model."""
    model, outputs = (REST_MODEL, REST_OUTPUTS) if two_branch else (MODEL, OUTPUTS)
    with np.load(outputs, allow_pickle=False) as f:
        recorded = {k: f[k] for k in f.files}
    return load_model(model), recorded.pop("input"), recorded


def record(two_branch: bool = False) -> None:
    DATA.mkdir(exist_ok=True)
    if two_branch:
        from tests.test_rest_stage import rest_window_model

        path, outputs, m, x = REST_MODEL, REST_OUTPUTS, rest_window_model().model, rest_input()
    else:
        from tests.tiny_model import tiny_model

        path, outputs, m, x = MODEL, OUTPUTS, tiny_model(), plain_input()
    save_model(m, path)
    model = load_model(path)
    np.savez_compressed(outputs, input=x, **run(StreamEngine(model, 160.0), x))
    print(f"wrote {path} and {outputs}")


if __name__ == "__main__":
    import sys

    record(two_branch="--two-branch" in sys.argv[1:])
