"""The study's signal path: DSP, features, classifier, decision stage."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from daemon.config.adaptation import AdaptationConfig, ArtifactConfig
from daemon.config.base import Section


class DspConfig(Section):
    sfreq: float = Field(160.0, gt=0, le=10_000, description="model sampling rate in Hz (streams are resampled to it)")
    band: tuple[float, float] = Field((5.0, 15.0), description="band-pass edges in Hz (low, high)")
    order: int = Field(4, ge=1, le=10, description="Butterworth order of the causal band-pass")
    derivative: bool = Field(True, description="use the time derivative x_t - x_{t-1}")
    bank: tuple[tuple[float, float], ...] = Field(
        (), max_length=16,
        description="filter bank: band edges of each branch, features concatenated (empty: the single band)",
    )
    rest_band: tuple[float, float] | None = Field(
        None, description="band of the rest stage's own branch (models with a rest stage; chosen by CV at "
        "training); null: the rest stage reads the left/right classifier's features",
    )

    @model_validator(mode="after")
    def _band_ok(self) -> DspConfig:
        for lo, hi in (self.band, *self.bank, *((self.rest_band,) if self.rest_band else ())):
            if not 0 < lo < hi < self.sfreq / 2:
                raise ValueError(f"band ({lo}, {hi}) must satisfy 0 < low < high < sfreq/2 = {self.sfreq / 2}")
        if self.rest_band is not None and tuple(self.rest_band) in self.intent_bands:
            raise ValueError(f"rest_band {self.rest_band} is a band of the left/right features already (use null)")
        return self

    @property
    def intent_bands(self) -> tuple[tuple[float, float], ...]:
        """The bands of the left/right classifier's branches: ``bank``, or the single ``band``."""
        return tuple(tuple(b) for b in self.bank) or (tuple(self.band),)

    @property
    def bands(self) -> tuple[tuple[float, float], ...]:
        """The bands of all branches: the left/right classifier's, then ``rest_band`` when set."""
        return self.intent_bands + ((tuple(self.rest_band),) if self.rest_band is not None else ())


class FeatureConfig(Section):
    window: int = Field(320, ge=16, le=16384, description="covariance window in samples (320 = 2 s at 160 Hz)")
    ensemble: tuple[Annotated[int, Field(ge=16, le=16384)], ...] = Field(
        (), max_length=8,
        description="window ensemble: one covariance per window and band (empty: the single window)",
    )
    kind: Literal["tangent", "covariance"] = Field(
        "tangent", description="feature: tangent-space vector, or the covariance's upper triangle"
    )
    regularization: Literal["eps", "shrinkage", "none"] = Field(
        "eps", description="eps: C + eps*trace(C)/n*I; shrinkage: (1-a)C + a*trace(C)/n*I"
    )
    eps: float = Field(1e-6, ge=0, le=1, description="relative ridge (fraction of the mean eigenvalue)")
    shrinkage: float = Field(0.05, ge=0, le=1, description="shrinkage intensity a when regularization=shrinkage")
    refresh_every: int = Field(
        4096, ge=1, le=1_000_000, description="recompute the running sums exactly every N samples (drift control)"
    )
    eig_refresh_every: int = Field(
        1, ge=1, le=100_000,
        description="fast mode only: update the whitened eigen-decomposition by rank-two steps and recompute "
        "it exactly every N samples (1 = eigh every sample, as in exact mode; see docs/performance.md)",
    )
    train_stride: int = Field(
        8, ge=1, le=1024, description="use every N-th window for training (neighbours are near duplicates)"
    )
    rest_window: int | None = Field(
        None, ge=16, le=16384,
        description="covariance window of the rest stage's own branch in samples (models with a rest stage; "
        "chosen by CV at training); null: the rest stage reads the left/right classifier's features",
    )


    @property
    def windows(self) -> tuple[int, ...]:
        """The windows of the branches: ``ensemble``, or the single ``window``."""
        return tuple(self.ensemble) or (self.window,)


class ClassifierConfig(Section):
    kind: Literal["svm", "logreg", "mlp", "forest", "mdm"] = Field(
        "svm", description="classifier: RBF-SVM (study), logistic regression, MLP, random forest, or MDM"
    )
    C: float = Field(1.0, gt=0, le=1e6, description="SVM / logistic-regression regularisation C")
    gamma: float | Literal["scale"] = Field(
        "scale", description="RBF gamma; 'scale' = 1 / (n_features * var(X))"
    )
    calibration_folds: int = Field(3, ge=2, le=20, description="folds of the sigmoid (Platt) calibration")
    hidden: int = Field(64, ge=1, le=4096, description="MLP hidden units")
    trees: int = Field(200, ge=1, le=5000, description="random forest: number of trees")
    seed: int = Field(0, ge=0, description="random seed of training")


class DecisionConfig(Section):
    threshold: float | None = Field(None, ge=0.5, le=1.0, description="delta: act only when max p > delta; "
                                    "null: the model's (CV at training for a model with a rest stage), else 0.6")
    queue: int = Field(16, ge=1, le=4096, description="q: number of last accepted predictions that vote")
    majority: float = Field(
        0.5, ge=0.5, lt=1.0, description="fraction of the queue a label must exceed to win the vote"
    )
    publish_every: int = Field(1, ge=1, le=1000, description="publish a decision every N chunks")
    policy: Literal["auto", "evidence", "study"] = Field(
        "auto", description="directives from: evidence accumulation, the study's threshold + queue + majority, "
        "or auto (evidence for a model with a rest stage, study for a binary model); see docs/decision.md"
    )
    mode: Literal["self_paced", "cued"] = Field(
        "self_paced", description="self_paced: a directive per commit; cued: exactly one directive per cue marker"
    )
    # Evidence levels: null = the model's own (chosen by CV at training), else the built-in default.
    tau_s: float | None = Field(None, gt=0, le=60, description="evidence policy: time constant of the leaky "
                                "evidence (s); null: the model's (CV at training), else 0.5")
    reject: float | None = Field(None, ge=0, le=10, description="evidence policy: rejection level (log-odds), "
                                 "below it a side re-arms and its rise ends; null: the model's, else 0.2")
    commit: float | None = Field(None, ge=0, le=10, description="evidence policy: commit level (log-odds); "
                                 "null: the model's, else 1")
    rest_gate: float | None = Field(None, ge=-10, le=10, description="evidence policy: commit only while the rest "
                                    "evidence (log-odds of p_rest) is at most this; null: the model's, else 10 (off)")
    dwell_s: float | None = Field(None, ge=0, le=10, description="evidence policy: evidence must hold the commit "
                                  "level this long (s); null: the model's, else 0.25")
    refractory_s: float | None = Field(None, ge=0, le=600, description="evidence policy: no commit this long after "
                                       "a commit (s); null: the model's, else 3")
    cue_span_s: tuple[float, float] | None = Field(
        None, description="cued mode: span after each cue (s) whose evidence answers it; "
        "null: the model's (CV at training), else [0.5, 2.0]"
    )
    cue_rule: Literal["mean_log_odds", "vote"] | None = Field(
        None, description="cued mode, evidence policy: answer with the sign of the span's mean "
        "log(p_right/p_left), or the side most of its samples favour (vote); null: the model's (CV at training), "
        "else mean_log_odds"
    )
    cue_reject: float = Field(
        0.0, ge=0, le=10, description="cued mode, evidence policy: answer none when the rule's evidence "
        "(|mean log(p_right/p_left)|, or the vote's margin |2 f_right - 1|) is below this"
    )

    @model_validator(mode="after")
    def _levels_ok(self) -> DecisionConfig:
        if self.reject is not None and self.commit is not None and self.reject > self.commit:
            raise ValueError(f"reject {self.reject} must not exceed commit {self.commit}")
        if self.cue_span_s is not None and not 0 <= self.cue_span_s[0] < self.cue_span_s[1] <= 60:
            raise ValueError(f"cue_span_s {self.cue_span_s} must satisfy 0 <= start < end <= 60")
        return self


class EngineConfig(Section):
    dsp: DspConfig = Field(default_factory=DspConfig, description="signal processing")
    features: FeatureConfig = Field(default_factory=FeatureConfig, description="covariance features")
    classifier: ClassifierConfig = Field(default_factory=ClassifierConfig, description="classifier")
    decision: DecisionConfig = Field(default_factory=DecisionConfig, description="decision stage")
    artifact: ArtifactConfig = Field(default_factory=ArtifactConfig, description="online artifact rejection (potato)")
    adaptation: AdaptationConfig = Field(
        default_factory=AdaptationConfig, description="unsupervised re-centring to session drift"
    )

    @property
    def branches(self) -> tuple[tuple[tuple[float, float], int], ...]:
        """(band, window) of each branch of the filter bank, bands outer: one branch unless
        ``dsp.bank`` or ``features.ensemble`` is set; ``features.rest_window`` adds the rest
        stage's branch, the band at that window, last."""
        own = tuple((b, w) for b in self.dsp.bands for w in self.features.windows)
        rw = self.features.rest_window
        return own if rw is None else (*own, (tuple(self.dsp.band), rw))

    @property
    def stage_branches(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Indices in :attr:`branches` read by the left/right classifier and by the rest stage:
        all branches for both, unless ``dsp.rest_band`` or ``features.rest_window`` gives the rest
        stage a branch of its own."""
        every = tuple(range(len(self.branches)))
        if self.features.rest_window is not None:
            return every[:-1], every[-1:]
        rest = self.dsp.rest_band
        if rest is None:
            return every, every
        own = tuple(i for i, (b, _) in enumerate(self.branches) if tuple(b) == tuple(rest))
        return tuple(i for i in every if i not in own), own

    @property
    def rest_has_own_branch(self) -> bool:
        """Whether the rest stage reads a branch of its own (``dsp.rest_band`` or ``features.rest_window``)."""
        return self.dsp.rest_band is not None or self.features.rest_window is not None

    @model_validator(mode="after")
    def _bank_ok(self) -> EngineConfig:
        rw = self.features.rest_window
        if rw is not None:
            if self.dsp.rest_band is not None or self.dsp.bank or self.features.ensemble:
                raise ValueError("features.rest_window needs single-branch left/right features and no dsp.rest_band")
            if rw == self.features.window:
                raise ValueError(f"rest_window {rw} is the left/right window already (use null)")
        if len(self.branches) > 1:
            if self.features.kind != "tangent":
                raise ValueError("a filter bank or window ensemble needs tangent-space features")
            if self.classifier.kind == "mdm":
                raise ValueError("a filter bank or window ensemble needs a vector classifier (not mdm)")
        refused = self.adaptation_refusal()
        if refused:
            raise ValueError(refused)
        return self

    def adaptation_refusal(self, artifact: ArtifactConfig | None = None,
                           adaptation: AdaptationConfig | None = None) -> str | None:
        """Why the potato / re-centring (``artifact`` / ``adaptation``, default this engine's
        own) cannot run on this engine, in the user's setting names; None when they can. Both
        work on the tangent vectors of every branch (one potato and one reference each)."""
        artifact = self.artifact if artifact is None else artifact
        adaptation = self.adaptation if adaptation is None else adaptation
        on = " and ".join(name for name, cfg in (("engine.artifact.enabled", artifact),
                                                 ("engine.adaptation.enabled", adaptation)) if cfg.enabled)
        if on and self.features.kind != "tangent":
            return f"{on} needs engine.features.kind: tangent (it is {self.features.kind!r})"
        if on and self.classifier.kind == "mdm":
            return f"{on} needs a tangent-space classifier (engine.classifier.kind is 'mdm', which reads covariances)"
        return None
