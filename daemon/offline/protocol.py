"""The cue protocol: randomised, balanced left/right trials with rest and action periods.

Pure scheduling (no bus, no clock): :func:`schedule` returns the cues; ``intentd protocol``
(:mod:`daemon.apps.protocol_app`) publishes them as markers at their times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: name -> (rest s, action s). "study": 5 s + 5 s; "robot": the robot protocol's 2 s + 2 s.
PRESETS: dict[str, tuple[float, float]] = {"study": (5.0, 5.0), "robot": (2.0, 2.0)}


@dataclass(frozen=True)
class Cue:
    """One marker to publish ``at`` seconds after the start: ``rest``, ``left``, ``right`` or ``go``."""

    at: float
    label: str
    duration: float


def schedule(n_trials: int, rest_s: float, action_s: float, seed: int | None = None,
             jitter_s: float = 0.0, go_after_s: float | None = None) -> list[Cue]:
    """``n_trials`` trials (rest then action), as many left as right, in random order.

    Parameters
    ----------
    n_trials : int
        Number of trials (odd: one side gets one more).
    rest_s, action_s : float
        Durations of the rest and action periods in seconds.
    seed : int, optional
        Seed of the order (and jitter); None draws a fresh one.
    jitter_s : float
        Uniform random extra rest in [0, jitter_s) per trial (anticipation control).
    go_after_s : float, optional
        Add a ``go`` cue this long after every left/right cue (0 <= go_after_s < action_s): the
        study's "move" command, when the robot is asked to act (``decision.mode: cued`` with
        ``service.cue_markers: [go]``).

    Returns
    -------
    list of Cue
        ``rest``, ``left``/``right`` (and ``go``) cues in time order; the last action ends at
        ``sum of the rest and action durations``.
    """
    if n_trials < 1 or rest_s < 0 or action_s <= 0 or jitter_s < 0:
        raise ValueError("need n_trials >= 1, rest_s >= 0, action_s > 0, jitter_s >= 0")
    if go_after_s is not None and not 0 <= go_after_s < action_s:
        raise ValueError(f"go_after_s must satisfy 0 <= go_after_s < action_s, got {go_after_s}")
    rng = np.random.default_rng(seed)
    sides = ["left", "right"] * (n_trials // 2) + ([str(rng.choice(["left", "right"]))] if n_trials % 2 else [])
    order = rng.permutation(sides)
    cues, t = [], 0.0
    for side in order:
        rest = rest_s + (float(rng.uniform(0, jitter_s)) if jitter_s else 0.0)
        if rest > 0:
            cues.append(Cue(t, "rest", rest))
        t += rest
        cues.append(Cue(t, str(side), action_s))
        if go_after_s is not None:
            cues.append(Cue(t + go_after_s, "go", 0.0))
        t += action_s
    return cues
