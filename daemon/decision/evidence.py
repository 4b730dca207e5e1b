"""Evidence accumulation: commit once per intention (docs/decision.md).

Per output sample with probabilities p(left | intention), p(right | intention) and p(rest)
(0 for a model without a rest stage), each side s gets the log-odds of "s and not rest"

    q_s = (1 - p_rest) * p_s,    z_s = log(q_s / (1 - q_s))   (q clipped to [Q_MIN, 1 - Q_MIN])

and its evidence is the leaky (exponential) average E_s <- a E_s + (1 - a) z_s with
a = exp(-1 / (tau_s * fs)): evidence older than a few tau ages out, rest probability drains it.
A side commits when E_s >= ``commit`` has held for ``dwell_s``, E_s is the larger of the two,
the side is armed and no commit happened in the last ``refractory_s``. A committed side re-arms
only once its evidence has fallen below ``reject`` (the rejection level): one directive per rise.
Abstentions (warm-up, bad windows, artifacts) carry no probability: the evidence decays toward
even odds (0) there.
"""

from __future__ import annotations

import math

import numpy as np

from daemon.decision.directive import Directive
from daemon.decision.stage import DecisionOutput
from daemon.decision.vocab import SIDES, Reason, Side

Q_MIN = 1e-3  # log-odds bounded to +-6.9 nats: one overconfident window cannot commit alone


def log_odds(p_side: np.ndarray, p_rest: np.ndarray | float = 0.0) -> np.ndarray:
    """log(q / (1 - q)) with q = (1 - p_rest) * p_side clipped to [Q_MIN, 1 - Q_MIN]."""
    q = np.clip((1.0 - np.asarray(p_rest, dtype=np.float64)) * np.asarray(p_side, dtype=np.float64),
                Q_MIN, 1.0 - Q_MIN)
    return np.log(q) - np.log1p(-q)


class EvidencePolicy:
    """Leaky log-odds accumulation with rejection/commit levels, dwell and refractory period.

    Parameters
    ----------
    fs : float
        Output rate (samples per second at the model rate); times are counted in samples.
    tau_s, reject, commit, dwell_s, refractory_s : float
        See the module docstring; ``reject <= commit``.
    """

    def __init__(self, fs: float, tau_s: float, reject: float, commit: float, dwell_s: float,
                 refractory_s: float) -> None:
        self.fs = fs
        self.tau_s, self.reject, self.commit = tau_s, reject, commit
        self.dwell_s, self.refractory_s = dwell_s, refractory_s
        self.a = math.exp(-1.0 / (tau_s * fs))
        self.reset()

    def reset(self) -> None:
        """Forget all evidence (after a gap): nothing commits from data before it."""
        self.e = [0.0, 0.0]
        self.armed = [True, True]
        self.rise = [None, None]  # sample count when E_s last rose above the rejection level
        self.held = [None, None]  # sample count since which E_s >= commit
        self.last_commit = -math.inf
        self.n = 0

    def step(self, p: np.ndarray | None, p_rest: float, abstain: Reason | None,
             position: int, t: float | None) -> tuple[DecisionOutput, Directive | None]:
        """One output sample: ``p`` = [p_left, p_right] given intention, or an abstention."""
        self.n += 1
        if abstain is not None or p is None:
            self.e = [self.a * e for e in self.e]
            z = None
        else:
            z = log_odds(np.asarray(p[:2]), p_rest)
            self.e = [self.a * e + (1.0 - self.a) * float(zs) for e, zs in zip(self.e, z, strict=True)]
        for s in (0, 1):
            e = self.e[s]
            if e < self.reject:
                self.rise[s] = None
                self.armed[s] = True
            elif self.rise[s] is None:
                self.rise[s] = self.n
            self.held[s] = (self.held[s] or self.n) if e >= self.commit else None
        best = 0 if self.e[0] >= self.e[1] else 1
        directive = None
        held = self.held[best]
        if (z is not None and held is not None and self.armed[best]
                and (self.n - held) / self.fs >= self.dwell_s
                and (self.n - self.last_commit) / self.fs >= self.refractory_s):
            self.armed[best] = False
            self.last_commit = self.n
            rise = self.rise[best] if self.rise[best] is not None else self.n
            directive = Directive(SIDES[best], float(p[best]), self.e[best], (self.n - rise) / self.fs,
                                  position, t=t)
        if abstain is not None or p is None:
            return DecisionOutput(Side.NONE, abstain or Reason.INVALID_WINDOW, None, None, 0, 0), directive
        if self.e[best] >= self.commit:
            label, reason = SIDES[best], Reason.OK
        elif self.e[best] < self.reject:
            label, reason = Side.NONE, Reason.BELOW_THRESHOLD
        else:
            label, reason = Side.NONE, Reason.NO_MAJORITY
        return DecisionOutput(label, reason, float(p[0]), float(p[1]), 0, 0), directive
