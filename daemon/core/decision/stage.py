"""Decision stage: score threshold, queue of the last q accepted predictions, majority vote."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from daemon.core.decision.vocab import SIDES, Reason, Side


@dataclass(frozen=True)
class DecisionOutput:
    label: Side
    reason: Reason
    p_left: float | None
    p_right: float | None
    votes_left: int
    votes_right: int


class DecisionStage:
    """A prediction enters the queue only when max(p) > ``threshold``; the decision is the label
    holding more than ``majority * queue`` votes of a queue of length ``queue``, else ``none``.

    Abstentions (warm-up, invalid windows, artifacts) do not vote; :meth:`reset` (after a gap)
    empties the queue so that no decision comes from data before the gap.
    """

    def __init__(self, threshold: float, queue: int, majority: float = 0.5) -> None:
        self.threshold = threshold
        self.q = queue
        self.majority = majority
        self._votes: deque[int] = deque(maxlen=queue)

    def reset(self) -> None:
        self._votes.clear()

    @property
    def votes(self) -> tuple[int, int]:
        right = sum(self._votes)
        return len(self._votes) - right, right

    def _verdict(self, reason_if_none: Reason, p: np.ndarray | None) -> DecisionOutput:
        n_left, n_right = self.votes
        need = self.majority * self.q
        label, reason = Side.NONE, Reason(reason_if_none)
        if n_left > need:
            label, reason = SIDES[0], Reason.OK
        elif n_right > need:
            label, reason = SIDES[1], Reason.OK
        pl, pr = (None, None) if p is None else (float(p[0]), float(p[1]))
        return DecisionOutput(label, reason, pl, pr, n_left, n_right)

    def labels(self, proba: np.ndarray) -> np.ndarray:
        """:meth:`step` over the rows of ``proba`` (n, 2) at once, a row whose p_left is NaN
        abstaining: the label codes (0 left, 1 right, -1 none) step would give, and the queue it
        would leave. For the offline searches, which replay the stage over long sequences.

        A row's label is the vote over the last ``queue`` accepted predictions up to it (the
        queue's running counts, from a cumulative sum); an abstention answers none.
        """
        p = np.asarray(proba, dtype=np.float64)
        valid = np.isfinite(p[:, 0])
        accepted = np.zeros(len(p), dtype=bool)
        accepted[valid] = np.max(p[valid], axis=1) > self.threshold
        votes = np.concatenate([np.array(self._votes, dtype=np.int64),
                                np.argmax(p[accepted], axis=1).astype(np.int64)])
        ahead = np.concatenate([[0], np.cumsum(votes)])
        newest = len(self._votes) + np.cumsum(accepted)  # votes counted up to each row
        right = ahead[newest] - ahead[np.maximum(newest - self.q, 0)]
        left = np.minimum(newest, self.q) - right
        need = self.majority * self.q
        codes = np.where(left > need, 0, np.where(right > need, 1, -1))
        codes[~valid] = -1
        self._votes.clear()
        self._votes.extend(votes[-self.q:].tolist())
        return codes

    def step(self, proba: np.ndarray | None, abstain: Reason | str | None = None) -> DecisionOutput:
        """One prediction (``proba`` = [p_left, p_right]) or one abstention with its reason."""
        if abstain is not None or proba is None:
            n_left, n_right = self.votes
            return DecisionOutput(Side.NONE, Reason(abstain or Reason.INVALID_WINDOW), None, None, n_left, n_right)
        if float(np.max(proba)) > self.threshold:
            self._votes.append(int(np.argmax(proba)))
            return self._verdict(Reason.NO_MAJORITY, proba)
        # As the study published it: below the threshold no vote is added, and the majority of
        # the queue still answers "ok".
        return self._verdict(Reason.BELOW_THRESHOLD, proba)
