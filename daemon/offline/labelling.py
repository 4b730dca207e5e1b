"""Per-sample labels and trial ids from cue events (and, see ``mocap_onsets``, from motion).

Label codes: 0 = left, 1 = right, -1 = unlabelled (rest or outside a trial).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from daemon.classifier.base import CLASSES

LEFT, RIGHT, NONE = 0, 1, -1


def cue_labels(
    n_samples: int, events: Sequence, sfreq: float, pre_s: float = 0.0, post_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Label each left/right event from ``pre_s`` before its onset to ``post_s`` after its end.

    ``events`` have ``onset`` and ``duration`` in samples and a ``label``. Returns
    (labels (n_samples,) int8, trials (n_samples,) int64 with -1 outside trials); trial ids
    count left/right events in order.
    """
    labels = np.full(n_samples, NONE, dtype=np.int8)
    trials = np.full(n_samples, -1, dtype=np.int64)
    trial = 0
    for ev in events:
        if ev.label not in CLASSES:
            continue
        a = max(0, ev.onset - int(round(pre_s * sfreq)))
        b = min(n_samples, ev.onset + ev.duration + int(round(post_s * sfreq)))
        labels[a:b] = CLASSES.index(ev.label)
        trials[a:b] = trial
        trial += 1
    return labels, trials
