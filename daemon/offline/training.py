"""``intentd train``'s per-subject training: the choices by cross-validation, then the final fit.

:func:`train_subject` runs the SVM grid (:mod:`daemon.offline.search`), the cross-subject
prior (:mod:`daemon.offline.prior`), the rest stage's structure, band and windows
(:mod:`daemon.offline.rest_search`) and the decision levels
(:mod:`daemon.offline.decision_search`), then fits the model on every training window
(:mod:`daemon.offline.fitting`). :func:`train_selected` chooses a whole pipeline instead
(:mod:`daemon.offline.candidates`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from threadpoolctl import threadpool_limits

from daemon.config.engine import EngineConfig
from daemon.datasets import Recording
from daemon.offline import candidates
from daemon.offline.candidates import Pipeline, Selection
from daemon.offline.decision_search import PolicyGrid
from daemon.offline.fitting import TrainResult, calibration_blocks, fit_model, labelled_from_cues
from daemon.offline.labelling import REST_SETTLE_S, RestWindows
from daemon.offline.prior import Prior, PriorError, choose_prior, prior_vectors
from daemon.offline.regions import CHANNEL_SETS, select
from daemon.offline.rest_search import choose_rest_band, choose_rest_stage, compare_rest_structures
from daemon.offline.search import SearchResult, SearchSpace, search
from daemon.offline.windows import Progress, RestStageCandidate, rest_window_s


@dataclass
class SubjectTraining:
    """A searched and fitted per-subject model: the fit, the search and the time it took."""

    result: TrainResult
    search: SearchResult | Selection  # the grid search, or the pipeline selection
    seconds: float


def train_subject(
    recordings: Sequence[Recording], base: EngineConfig, space: SearchSpace | None = None,
    provenance: dict | None = None, progress: Progress | None = None, rest: bool = True,
    policy_grid: PolicyGrid | None = None, cue_offset_s: float = 0.0,
    rest_bands: Sequence[tuple[float, float]] = (), prior_sources: dict[str, Sequence[Recording]] | None = None,
    rest_stages: Sequence[RestStageCandidate] | None = None,
) -> SubjectTraining:
    """Grid search (grouped CV) then the final fit of the best candidate on all recordings.

    Parameters
    ----------
    recordings : sequence of Recording
        Training runs of one subject with left/right cue events.
    base : EngineConfig
        Settings that are not searched.
    space : daemon.offline.search.SearchSpace, optional
    provenance : dict, optional
        Extra provenance stored in the artifact (dataset, subject, runs).
    progress : callable, optional
        ``progress(what, done, total)``.
    rest : bool
        Learn a rest stage from the recordings' rest events (clean rest, see
        :mod:`daemon.offline.labelling`) and choose the evidence policy's levels and the study
        stage's threshold by CV (:func:`daemon.offline.decision_search.search_decision`). Without rest
        events the model is binary and keeps the configured threshold.
    policy_grid : daemon.offline.decision_search.PolicyGrid, optional
    rest_bands : sequence of (low, high)
        Candidate bands of the rest stage's own branch (``dsp.rest_band``), chosen by
        :func:`daemon.offline.rest_search.choose_rest_band` against the left/right features; empty
        (the default): the rest stage reads the left/right features.
    rest_stages : sequence of daemon.offline.windows.RestStageCandidate, optional
        Candidates for the windows and features the rest stage learns from, chosen with the
        decision levels by :func:`daemon.offline.rest_search.choose_rest_stage` (default:
        :func:`daemon.offline.rest_search.rest_stage_candidates`).
    cue_offset_s : float
        Cued mode's cue relative to each left/right event (s): 0 when those markers are the
        cues, the go delay when go markers are (see :func:`daemon.offline.decision_search.search_decision`).
    prior_sources : dict of name -> recordings, optional
        Other subjects' training runs: a cross-subject prior at the searched features, whose
        weight (or none) leave-one-run-out CV chooses (:mod:`daemon.offline.prior`). It needs
        at least two training runs; with one it is skipped (said in the provenance).
    """
    t0 = time.perf_counter()
    found = search(recordings, base, space, progress=progress)
    engine = found.engine(base)
    shift = found.best.shift
    recs = [select(r, CHANNEL_SETS[found.best.channels]) for r in recordings]
    with_rest = rest and any(e.label == "rest" for r in recs for e in r.events)
    settle = REST_SETTLE_S if with_rest else None
    prov = {
        "labelling": {"source": "cue", "pre_s": 0.0 - shift, "post_s": shift,
                      **({"rest_settle_s": settle} if with_rest else {})},
        "channel_set": found.best.channels,
        "search": {
            "best": found.table()[0],
            "n_candidates": len(found.candidates),
        },
        **(provenance or {}),
    }
    with threadpool_limits(1):
        prior = None
        whole = None  # the rest stage's whole-window length, when it learns from whole windows only
        if prior_sources:
            prior, engine, prov["prior_cv"] = _choose_prior(recs, engine, shift, prior_sources, progress)
        if with_rest:
            if progress:
                progress("decision levels (out-of-fold)", 0, 1)
            prov["rest_structure_cv"] = compare_rest_structures(recs, engine, shift)
            if rest_bands:
                rb = choose_rest_band(recs, engine, shift, (None, *(tuple(b) for b in rest_bands)))
                engine = engine.model_copy(update={"dsp": engine.dsp.model_copy(update={"rest_band": rb.band})})
                prov["rest_band_cv"] = {"chosen": None if rb.band is None else list(rb.band),
                                        "candidates": rb.table()}
            ds, chosen, rest_stage_cv = choose_rest_stage(recs, engine, shift, policy_grid, cue_offset_s, prior,
                                                          rest_stages)
            engine = chosen.engine(engine)
            whole = rest_window_s(engine) if chosen.windows is RestWindows.WHOLE else None
            prov["labelling"]["rest_windows"] = RestWindows(chosen.windows).value
            engine = engine.model_copy(update={"decision": engine.decision.model_copy(
                update={**ds.best.settings(), "cue_span_s": ds.cue_span, "cue_rule": ds.cue_rule.value,
                        "threshold": ds.threshold})})
            prov["decision_search"] = {"best": {**ds.best.settings(), "cv_directive_accuracy": ds.best.directive_accuracy,
                                                "cv_false_directives_per_min": ds.best.false_per_min},
                                       "curve": ds.curve(), "n_candidates": len(ds.candidates),
                                       "cue_span_s": list(ds.cue_span), "cue_rule": ds.cue_rule.value,
                                       "cue_rules": ds.cue_rules, "rest_stage": rest_stage_cv,
                                       "cue_spans": [{"span_s": list(k), "cv_directive_accuracy": v}
                                                     for k, v in ds.cue_spans.items()],
                                       "threshold": ds.threshold,
                                       "thresholds": [{"threshold": k, "cv_decision_accuracy": v}
                                                      for k, v in ds.thresholds.items()]}
            if progress:
                progress("decision levels (out-of-fold)", 1, 1)
        items = [calibration_blocks(labelled_from_cues(r, -shift, shift, settle, whole)) for r in recs]
        result = fit_model(items, engine, prov, prior)
    return SubjectTraining(result, found, time.perf_counter() - t0)


def refuse_own_recordings(recs: Sequence[Recording], sources: dict[str, Sequence[Recording]]) -> None:
    """Raise :class:`~daemon.offline.prior.PriorError` if a prior source holds any of the
    training recordings ``recs`` (by source name): a subject is never its own prior."""
    own = {r.source for r in recs if r.source}
    for name, rs in sources.items():
        if own & {r.source for r in rs}:
            raise PriorError(f"prior subject {name} holds training recordings of this subject")


def _choose_prior(recs: Sequence[Recording], engine: EngineConfig, shift: float,
                  sources: dict[str, Sequence[Recording]], progress: Progress | None = None,
                  ) -> tuple[Prior | None, EngineConfig, dict]:
    """(prior or None, engine with the chosen C, provenance) by leave-one-run-out CV."""
    refuse_own_recordings(recs, sources)
    if len(recs) < 2:
        return None, engine, {"skipped": "leave-one-run-out CV needs at least two training runs"}
    if progress:
        progress("cross-subject prior (leave one run out)", 0, 1)
    pv = prior_vectors(list(sources.values()), list(sources), engine, recs[0].channels, shift)
    choice = choose_prior(recs, engine, shift, pv)
    prov = {"subjects": list(sources), "n_windows": int(len(pv.y)), "chosen_weight": choice.weight,
            "C": choice.C, "candidates": choice.table()}
    if progress:
        progress("cross-subject prior (leave one run out)", 1, 1)
    if choice.weight is None:
        return None, engine, prov
    clf = engine.classifier.model_copy(update={"C": choice.C})
    return pv.with_weight(choice.weight), engine.model_copy(update={"classifier": clf}), prov


def train_selected(
    recordings: Sequence[Recording], base: EngineConfig, pipelines: Sequence[Pipeline] | None = None,
    provenance: dict | None = None, progress: Progress | None = None,
) -> SubjectTraining:
    """Choose a whole pipeline by nested block CV, then fit it on all ``recordings``.

    See :func:`daemon.offline.candidates.select_pipeline`. The model is trained on the cue
    span (no label shift) with the C chosen by block CV on all training trials.

    Parameters
    ----------
    recordings : sequence of Recording
        Training runs of one subject with left/right cue events.
    base : EngineConfig
        Settings that the pipelines do not set (order, regularisation, decision stage).
    pipelines : sequence of Pipeline, optional
        Candidates, simplest first (default ``candidates.DEFAULT_PIPELINES``).
    provenance : dict, optional
    progress : callable, optional
        ``progress(what, done, total)``.
    """
    t0 = time.perf_counter()
    with threadpool_limits(1):
        sel = candidates.select_pipeline(recordings, base, pipelines or candidates.DEFAULT_PIPELINES,
                                         progress=progress)
        p = sel.chosen.pipeline
        engine = p.engine(base, C=sel.C)
        recs = [select(r, CHANNEL_SETS[p.channels]) for r in recordings]
        items = [calibration_blocks(labelled_from_cues(r)) for r in recs]
        prov = {
            "labelling": {"source": "cue", "pre_s": 0.0, "post_s": 0.0},
            "channel_set": p.channels,
            "selection": {"chosen": p.name, "pipeline": p.describe(), "C": sel.C, "candidates": sel.table()},
            **(provenance or {}),
        }
        result = fit_model(items, engine, prov)
    return SubjectTraining(result, sel, time.perf_counter() - t0)
