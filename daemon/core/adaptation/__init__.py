"""Live-path robustness: online Riemannian potato and unsupervised re-centring.

Both work in the tangent space the classifier already computes (no extra eigendecomposition
per sample): see ``docs/adaptation.md``.
"""

from daemon.core.adaptation.live import LiveAdaptation
from daemon.core.adaptation.potato import OnlinePotato
from daemon.core.adaptation.recentering import Recentering, project

__all__ = ["LiveAdaptation", "OnlinePotato", "Recentering", "project"]
