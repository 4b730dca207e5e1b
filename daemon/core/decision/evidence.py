"""Evidence accumulation: commit once per intention (docs/decision.md).

Per output sample with p(left | intention), p(right | intention) and p(rest) (0 for a model
without a rest stage), two leaky (exponential) averages with a = exp(-1 / (tau_s * fs)):

    side evidence  E <- a E + (1 - a) (1 - p_rest) log(p_right / p_left)
    rest evidence  R <- a R + (1 - a) log(p_rest / (1 - p_rest))

(probabilities clipped to [Q_MIN, 1 - Q_MIN]). Evidence older than a few tau ages out, and rest
probability drains the side evidence (its new input is weighted by 1 - p_rest) and raises R.
The side sign(E) commits when |E| >= ``commit`` and R <= ``rest_gate`` have held together for
``dwell_s``, the side is armed and no commit happened in the last ``refractory_s``. A committed
side re-arms only once |E| has fallen below ``reject`` (the rejection level) or E changed sign:
one directive per rise. Abstentions (warm-up, bad windows, artifacts) carry no probability:
both evidences decay toward 0 there.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from daemon.core.decision.directive import Directive
from daemon.core.decision.stage import DecisionOutput
from daemon.core.decision.vocab import SIDES, Reason, Side

Q_MIN = 1e-3  # log-odds bounded to +-6.9 nats: one overconfident window cannot commit alone


def logit(p: np.ndarray | float) -> np.ndarray | float:
    """log(p / (1 - p)) with p clipped to [Q_MIN, 1 - Q_MIN] (a float for a float: the live
    path calls it three times per sample, where numpy's scalar overhead was most of its cost)."""
    if isinstance(p, float):
        q = min(max(p, Q_MIN), 1.0 - Q_MIN)
        return math.log(q) - math.log1p(-q)
    q = np.clip(np.asarray(p, dtype=np.float64), Q_MIN, 1.0 - Q_MIN)
    return np.log(q) - np.log1p(-q)


class EvidencePolicy:
    """Leaky side and rest evidence with rejection/commit levels, rest gate, dwell and refractory.

    Parameters
    ----------
    fs : float
        Output rate (samples per second); times are counted in samples.
    tau_s, reject, commit, rest_gate, dwell_s, refractory_s : float
        See the module docstring; ``0 <= reject <= commit``.
    """

    def __init__(self, fs: float, tau_s: float, reject: float, commit: float, dwell_s: float,
                 refractory_s: float, rest_gate: float = math.inf) -> None:
        self.fs = fs
        self.tau_s, self.reject, self.commit, self.rest_gate = tau_s, reject, commit, rest_gate
        self.dwell_s, self.refractory_s = dwell_s, refractory_s
        self.a = math.exp(-1.0 / (tau_s * fs))
        self.reset()

    def reset(self) -> None:
        """Forget all evidence (after a gap): nothing commits from data before it."""
        self.e = 0.0  # signed side evidence: > 0 right, < 0 left
        self.r = 0.0  # rest evidence
        self.armed = [True, True]
        self.rise: int | None = None  # sample count when |E| last rose above the rejection level
        self.held: int | None = None  # sample count since which the commit condition holds
        self.last_commit = -math.inf
        self.n = 0
        self.ready = False  # the commit condition (|E| >= commit, R <= rest_gate) at the last sample

    @property
    def side(self) -> int:
        return int(self.e > 0)

    def _advance(self, z: float, p_rest: float, lr: float, valid: bool) -> bool:
        """The state machine, one output sample: ``z`` half the side log-odds, ``lr`` the rest
        log-odds (ignored unless ``valid``). True when sign(E) commits at this sample."""
        self.n += 1
        a = self.a
        if valid:
            self.e = a * self.e + (1.0 - a) * (1.0 - p_rest) * z
            self.r = a * self.r + (1.0 - a) * lr
        else:
            self.e *= a
            self.r *= a
        s, mag = self.side, abs(self.e)
        if mag < self.reject:
            self.rise = None
            self.armed = [True, True]
        else:
            if self.rise is None:
                self.rise = self.n
            self.armed[1 - s] = True  # the other side re-arms when the sign flips
        self.ready = mag >= self.commit and self.r <= self.rest_gate
        self.held = (self.held or self.n) if self.ready else None
        if (valid and self.held is not None and self.armed[s]
                and (self.n - self.held) / self.fs >= self.dwell_s
                and (self.n - self.last_commit) / self.fs >= self.refractory_s):
            self.armed[s] = False
            self.last_commit = self.n
            return True
        return False

    def step(self, p: np.ndarray | None, p_rest: float, abstain: Reason | None,
             position: int, t: float | None) -> tuple[DecisionOutput, Directive | None]:
        """One output sample: ``p`` = [p_left, p_right] given intention, or an abstention."""
        valid = abstain is None and p is not None
        z = lr = 0.0
        if valid:
            z = float(logit(p[1]) - logit(p[0])) / 2.0
            lr = float(logit(p_rest))
        committed = self._advance(z, p_rest, lr, valid)
        s, mag = self.side, abs(self.e)
        directive = None
        if committed:
            rise = self.rise if self.rise is not None else self.n
            directive = Directive(SIDES[s], float(p[s]), mag, (self.n - rise) / self.fs, position, t=t)
        if not valid:
            return DecisionOutput(Side.NONE, abstain or Reason.INVALID_WINDOW, None, None, 0, 0), directive
        if self.ready:
            label, reason = SIDES[s], Reason.OK
        elif mag < self.reject:
            label, reason = Side.NONE, Reason.BELOW_THRESHOLD
        else:
            label, reason = Side.NONE, Reason.NO_MAJORITY
        return DecisionOutput(label, reason, float(p[0]), float(p[1]), 0, 0), directive

    def commits(self, p: np.ndarray, p_rest: np.ndarray) -> list[tuple[int, Side]]:
        """Feed a whole sequence; the (row, side) of every directive, as :meth:`step` would commit them.

        ``p`` holds rows [p_left, p_right] (NaN: an abstention), ``p_rest`` the rest probability
        of each row. The same arithmetic as :meth:`_advance`, arranged for whole arrays: the two
        evidences are first-order recursions (``lfilter`` adds the same products in the same
        order, so they are equal to the last bit), the commit condition and its runs are array
        operations, and only the rows where a commit is possible are visited one by one. The
        offline searches replay the live policy with it; the state afterwards is the one
        :meth:`step` would leave (``tests/test_directives.py``).
        """
        p = np.asarray(p, dtype=np.float64)
        m = len(p)
        if m == 0:
            return []
        valid = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1])
        with np.errstate(invalid="ignore"):
            z = (logit(p[:, 1]) - logit(p[:, 0])) / 2.0
            lr = logit(p_rest)
        pr = np.where(valid, p_rest, 0.0)
        a = self.a
        # E <- a E + (1 - a)(1 - p_rest) z (valid), a E (abstention): y[k] = x[k] + a y[k-1].
        e = lfilter([1.0], [1.0, -a], np.where(valid, (1.0 - a) * (1.0 - pr) * z, 0.0), zi=[a * self.e])[0]
        r = lfilter([1.0], [1.0, -a], np.where(valid, (1.0 - a) * lr, 0.0), zi=[a * self.r])[0]
        n = self.n + 1 + np.arange(m)
        mag, side = np.abs(e), (e > 0).astype(np.int64)
        below = mag < self.reject
        ready = (mag >= self.commit) & (r <= self.rest_gate)
        # held: the count at which the current run of the commit condition began
        starts = ready & ~np.r_[self.held is not None, ready[:-1]]
        held = np.where(starts, n, 0)
        if ready[0] and not starts[0]:
            held[0] = self.held
        held = np.maximum.accumulate(held)
        dwell = (n - held) / self.fs >= self.dwell_s
        # side k re-arms where |E| < reject or the other side leads (rearms[k]: how many so far)
        rearms = [np.cumsum(below | (side != k)) for k in (0, 1)]
        last = [None, None]  # row of the last commit of each side in this call
        out = []
        for j in np.flatnonzero(valid & ready & dwell).tolist():
            s = int(side[j])
            armed = (self.armed[s] or rearms[s][j] > 0) if last[s] is None else rearms[s][j] > rearms[s][last[s]]
            if armed and (int(n[j]) - self.last_commit) / self.fs >= self.refractory_s:
                last[s] = j
                self.last_commit = int(n[j])
                out.append((j, SIDES[s]))
        self.armed = [bool((self.armed[k] or rearms[k][-1] > 0) if last[k] is None
                           else rearms[k][-1] > rearms[k][last[k]]) for k in (0, 1)]
        low = np.flatnonzero(below)
        if below[-1]:
            self.rise = None
        elif len(low):
            self.rise = int(n[low[-1] + 1])
        elif self.rise is None:
            self.rise = int(n[0])
        self.e, self.r, self.n = float(e[-1]), float(r[-1]), int(n[-1])
        self.ready = bool(ready[-1])
        self.held = int(held[-1]) if self.ready else None
        return out
