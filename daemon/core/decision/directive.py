"""A directive: one committed intention, the event a robot acts on."""

from __future__ import annotations

from dataclasses import dataclass

from daemon.core.decision.vocab import Side


@dataclass(frozen=True)
class Directive:
    """One commit of the decision policy (or the answer to one cue in cued mode).

    Parameters
    ----------
    side : Side
        ``LEFT`` or ``RIGHT``; ``NONE`` only as cued mode's explicit no-decision.
    probability : float or None
        p(side | intention) at the commit (cued mode: its mean over the cue span); None for NONE.
    evidence : float
        The accumulated evidence at the commit, in log-odds (nats): the evidence policy's leaky
        average of log(q / (1 - q)) with q = p(side and not rest); cued mode: the mean over the
        span of log(p_side / p_other); study policy: the side's share of the vote queue.
    rise_s : float
        Seconds since the evidence started rising (crossed the rejection level; cued mode: the
        span covered; study policy: since the side's first vote in the queue).
    position : int
        Index into ``ChunkResult.decisions`` of the output sample that committed.
    cue, t_cue : str or None, float or None
        Cued mode: the cue label answered and its time (same clock as the chunk times).
    t : float or None
        Time of the committing output sample's newest input sample (same clock as ``t0``).
    """

    side: Side
    probability: float | None
    evidence: float
    rise_s: float
    position: int
    cue: str | None = None
    t_cue: float | None = None
    t: float | None = None
