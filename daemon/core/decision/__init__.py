"""Decision layer: per-sample decisions (study threshold/queue/majority or evidence) and directives."""

from daemon.core.decision.directive import Directive
from daemon.core.decision.evidence import EvidencePolicy, logit
from daemon.core.decision.policy import DecisionPolicy, effective, resolve_policy
from daemon.core.decision.stage import DecisionOutput, DecisionStage
from daemon.core.decision.vocab import (
    ABSTENTIONS,
    SIDES,
    CueKind,
    Mode,
    Policy,
    Reason,
    Side,
    cue_kind,
)

__all__ = [
    "ABSTENTIONS", "SIDES", "CueKind", "DecisionOutput", "DecisionPolicy", "DecisionStage", "Directive",
    "EvidencePolicy", "Mode", "effective", "Policy", "Reason", "Side", "cue_kind", "logit", "resolve_policy",
]
