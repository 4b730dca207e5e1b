import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from daemon.core.engine import StreamEngine
from tests.engine_fixtures import recording, trained


@pytest.mark.realdata
def test_engine_abstains_on_nan_flat_and_refills_after(shared_data):
    res = trained(shared_data, "svm")
    rec = recording(shared_data, 1, 7)
    x = rec.data[:3000].copy()
    x[1000, 5] = np.nan
    x[2000:, 10] = 3.0  # electrode dies at sample 2000
    with threadpool_limits(1):
        eng = StreamEngine(res.model, rec.sfreq)
        out = [eng.process(x[i : i + 50]) for i in range(0, 3000, 50)]
    reasons = [d.reason for o in out for d in o.decisions]
    assert len(reasons) == 2999  # the NaN row is dropped
    assert set(reasons[:319]) == {"warmup"}
    assert "warmup" not in reasons[319:999]
    assert set(reasons[1000 : 1000 + 319]) == {"warmup"} and reasons[999] != "warmup"  # window refills after the bad sample
    assert any(r not in ("warmup", "invalid_window") for r in reasons[1000 + 319 : 1999])
    # Flat channel: windows that contain only the dead channel's constant value abstain.
    assert set(reasons[1999 + 320 + 240 :]) == {"invalid_window"}  # after the filter transient
    assert eng.counters.nonfinite_samples == 1 and eng.counters.flat_windows > 0


@pytest.mark.realdata
def test_engine_resamples_250hz_stream(shared_data):
    """A 250 Hz stream gives 160 predictions per second."""
    from daemon.core.dsp import StreamingResampler

    res = trained(shared_data, "svm")
    rec = recording(shared_data, 1, 7)
    # Make a 250 Hz version of the recording (the resampler is tested exactly elsewhere).
    x250 = StreamingResampler(160.0, 250.0, 64).process(rec.data[:4000])
    with threadpool_limits(1):
        eng = StreamEngine(res.model, 250.0)
        n = sum(eng.process(x250[i : i + 25]).n for i in range(0, len(x250), 25))
    assert abs(n - len(x250) * 160 / 250) <= 1
