"""Today's binary models keep today's behaviour: the same decisions, the same probabilities.

``tests/data/binary_svm_v1.npz`` is a binary (left/right) model saved before the rest class and
the evidence policy existed, and ``binary_svm_v1_decisions.npz`` the probabilities and decisions
the engine of that time produced on a fixed synthetic input streamed in 16-sample chunks.
Probabilities agree to 1e-12, not to the bit: numpy's vectorised loops differ in the last bits
between CPUs (AVX-512 or not; measured 9e-15 apart), and a change of the math moves them by far
more. Labels, reasons and votes are compared exactly.
"""

from pathlib import Path

import numpy as np

from daemon.core.engine import StreamEngine
from daemon.core.model import load_model
from tests.tiny_model import synthetic

DATA = Path(__file__).parent / "data"


def test_binary_model_decisions_bit_for_bit():
    model = load_model(DATA / "binary_svm_v1.npz")
    want = np.load(DATA / "binary_svm_v1_decisions.npz", allow_pickle=False)
    x = synthetic(n_trials=6, seed=7).data
    eng = StreamEngine(model, 160.0)
    outs = [eng.process(x[a : a + 16]) for a in range(0, len(x), 16)]
    proba = np.concatenate([o.proba for o in outs])
    dec = [d for o in outs for d in o.decisions]
    np.testing.assert_array_equal(np.isnan(proba), np.isnan(want["proba"]))
    np.testing.assert_allclose(proba, want["proba"], rtol=0, atol=1e-12)
    assert [d.label for d in dec] == want["label"].tolist()
    assert [d.reason for d in dec] == want["reason"].tolist()
    assert [[d.votes_left, d.votes_right] for d in dec] == want["votes"].tolist()
