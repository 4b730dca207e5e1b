"""Decision stage: threshold, queue, majority vote."""

from daemon.decision.stage import DecisionOutput, DecisionStage

__all__ = ["DecisionOutput", "DecisionStage"]
