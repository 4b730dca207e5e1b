"""Typed vocabularies of the decision layer; the values are the wire strings.

Each is a :class:`enum.StrEnum`, so a member compares equal to (and serialises as) its string:
``Side.LEFT == "left"``. Configuration keeps plain ``Literal`` strings (config sits below the
math layer); :class:`Policy`, :class:`Mode` and :class:`CueRule` convert them.
"""

from __future__ import annotations

from enum import StrEnum


class Side(StrEnum):
    """What a decision or directive names. ``NONE``: no side (per-sample ``none``, or cued mode's
    explicit no-decision)."""

    LEFT = "left"
    RIGHT = "right"
    NONE = "none"


SIDES = (Side.LEFT, Side.RIGHT)  # index = classifier column (0 left, 1 right)


class Reason(StrEnum):
    """Why a per-sample decision is what it is (the wire's ``DecisionReason`` minus ``late``)."""

    OK = "ok"
    BELOW_THRESHOLD = "below_threshold"
    NO_MAJORITY = "no_majority"
    WARMUP = "warmup"
    INVALID_WINDOW = "invalid_window"
    ARTIFACT = "artifact"


ABSTENTIONS = frozenset({Reason.WARMUP, Reason.INVALID_WINDOW, Reason.ARTIFACT})


class Policy(StrEnum):
    """How decisions become directives (``decision.policy``).

    ``study``: the published threshold + queue + majority vote; ``evidence``: leaky evidence
    accumulation with rejection/commit levels (docs/decision.md); ``auto``: ``evidence`` for a
    model with a rest stage, ``study`` for a binary (left/right only) model.
    """

    AUTO = "auto"
    STUDY = "study"
    EVIDENCE = "evidence"


class Mode(StrEnum):
    """``self_paced``: directives whenever the policy commits; ``cued``: exactly one per cue."""

    SELF_PACED = "self_paced"
    CUED = "cued"


class CueRule(StrEnum):
    """How the evidence policy answers a cue from the samples of its span (``decision.cue_rule``).

    ``mean_log_odds``: the sign of the mean log(p_right / p_left); ``vote``: the side most of the
    samples favour (each sample one vote, whatever its confidence).
    """

    MEAN_LOG_ODDS = "mean_log_odds"
    VOTE = "vote"


class CueKind(StrEnum):
    """Marker labels that open a cued decision. ``go`` asks for either side; ``left``/``right``
    also name the side the user was asked for (used by the outcome metrics). A ``rest`` marker
    (or any other label) is not a cue."""

    GO = "go"
    LEFT = "left"
    RIGHT = "right"


def cue_kind(label: str) -> CueKind | None:
    """The cue a marker label stands for (case-insensitive), or None when it is not a cue."""
    try:
        return CueKind(label.strip().lower())
    except ValueError:
        return None
