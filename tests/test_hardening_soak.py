"""The soak benchmark's CI version: 8 streams x 64 channels at 160 Hz for 2 minutes through a
real router process and a 2-worker daemon; 0 drops, every decision, bounded memory."""

import json
import subprocess
import sys

import pytest

from tests.hardening_fixtures import ROOT


@pytest.mark.slow
def test_soak_two_minutes_eight_streams():
    proc = subprocess.run([sys.executable, "benchmarks/soak.py", "--seconds", "120", "--streams", "8"],
                          cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.stdout.strip(), proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    print("SOAK", json.dumps(result))
    assert result["streams"] == 8 and result["channels"] == 64
    assert result["drops"] == 0 and result["unseen"] == 0 and result["chunks_rejected"] == {}
    assert result["decisions"] == result["decisions_expected"]
    assert result["samples_out"] == result["samples_in"]
    assert result["rss_growth_pct"] < 5.0
    assert result["daemon_exit"] == 0 and proc.returncode == 0
