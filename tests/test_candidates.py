"""Pipeline selection: nested block CV on the training recordings only, one-standard-error rule."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import parse_config
from daemon.core.engine import StreamEngine
from daemon.offline import candidates as cd
from daemon.offline.training import train_selected
from tests.tiny_model import SEARCH_CHANNELS, cued_run, spy_on_windows

FS = 160.0
CHANNELS = SEARCH_CHANNELS
NARROW = cd.Pipeline("ts_20-40", "all", ((20.0, 40.0),))
WIDE = cd.Pipeline("fb_2", "all", ((8.0, 12.0), (20.0, 40.0)))


def scored(name: str, folds: tuple[float, ...]) -> cd.Scored:
    return cd.Scored(cd.Pipeline(name, "all", ((8.0, 30.0),)), folds, (1.0,) * len(folds))


def test_paired_one_standard_error_rule_prefers_the_simpler_within_the_noise():
    simple = scored("simple", (0.70, 0.62, 0.75, 0.65))
    noisy = scored("noisy", (0.80, 0.55, 0.85, 0.60))  # +0.02 on average, +-0.05 paired s.e.
    steady = scored("steady", (0.73, 0.66, 0.77, 0.69))  # +0.03 on every fold but one
    assert cd.choose([simple, noisy]) is simple
    assert cd.choose([simple, steady]) is steady
    assert cd.choose([simple, steady, noisy]) is steady  # compared with the current choice
    assert cd.choose([simple, scored("worse", (0.6, 0.5, 0.6, 0.5))]) is simple


def test_pipeline_engine_runs_the_bank_and_validates_options():
    base = parse_config({}, {}).engine
    e = WIDE.engine(base, C=0.1)
    assert e.branches == (((8.0, 12.0), 320), ((20.0, 40.0), 320))
    assert e.classifier.kind == "logreg" and e.classifier.C == 0.1
    assert NARROW.engine(base).branches == (((20.0, 40.0), 320),)
    with pytest.raises(ValueError, match="channel set"):
        cd.Pipeline("x", "everything", ((8.0, 30.0),))
    with pytest.raises(ValueError, match="classifier"):
        cd.Pipeline("x", "all", ((8.0, 30.0),), classifier="mdm")


def test_selection_reads_only_the_training_recordings_and_finds_the_rhythm(monkeypatch):
    """Every covariance the selection and the final fit compute comes from the recordings
    passed in (the training runs): a held-out run cannot take part in any choice."""
    import daemon.offline.windows as windows

    train = [cued_run(seed=3), cued_run(seed=4)]
    seen = spy_on_windows(monkeypatch, cd, windows)
    st = train_selected(train, parse_config({}, {}).engine, pipelines=(NARROW, WIDE))
    assert seen == {"synthetic:3", "synthetic:4"}
    sel = st.search
    names = [s.pipeline.name for s in sel.scored]
    assert names == ["ts_20-40", "fb_2"]
    assert sel.scored[0].mean < 0.75 < sel.scored[1].mean  # 20-40 Hz holds no class information
    assert sel.chosen.pipeline is WIDE
    model = st.result.model
    assert model.engine.branches == WIDE.engine(parse_config({}, {}).engine).branches
    assert model.provenance["selection"]["chosen"] == "fb_2"
    test = cued_run(seed=5)
    proba = StreamEngine(model, FS).process(test.data).proba
    ok = np.isfinite(proba[:, 0])
    assert ok.sum() > 0.9 * len(proba)
