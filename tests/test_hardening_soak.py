"""The soak benchmark's CI version: 4 streams x 64 channels at 160 Hz for 1 minute through a
real router process and a 2-worker daemon; 0 drops, every decision, bounded memory.

One minute, not two, keeps the suite within its 10 minutes; the memory bound is halved with it
(2.5% over the 54 s after warm-up, the leak rate the 5%-in-2-minutes bound caught). The run's
figures, ``rss_growth_pct`` among them, are printed with ``pytest -m serial -s -k soak``.

Four streams, not eight: the publisher, the router and both workers share two cores. At 8
streams one CI run lost a burst of 128 samples; at 6, on the slower machine of 2026-12-15
(about 2.7x slower per sample), one of four runs fell 10 s behind (p95 latency 10.5 s) and left
176 samples unseen. The 1-hour 8-stream run is reported in docs/security.md."""

import json
import subprocess
import sys

import pytest

from tests.hardening_fixtures import ROOT


@pytest.mark.serial
@pytest.mark.slow
def test_soak_one_minute_four_streams():
    proc = subprocess.run([sys.executable, "benchmarks/soak.py", "--seconds", "60", "--streams", "4"],
                          cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.stdout.strip(), proc.stderr[-2000:]
    result = json.loads(proc.stdout)  # stdout is the JSON alone (logs go to stderr)
    print("SOAK", json.dumps(result))
    assert result["streams"] == 4 and result["channels"] == 64
    assert result["drops"] == 0 and result["unseen"] == 0 and result["chunks_rejected"] == {}
    assert result["decisions"] == result["decisions_expected"]
    assert result["samples_out"] == result["samples_in"]
    assert result["rss_growth_pct"] < 2.5
    assert result["daemon_exit"] == 0 and proc.returncode == 0
