"""The figures of docs/adaptation.md that are not accuracies (those are benchmarks/robustness.py).

    python benchmarks/adaptation_figures.py [--data ../shared/data] [--subjects 1,2,3,4]
                                            [--sections dsp_gain,potato_cost,log_distance,flag_rates]

Prints JSON; one thread throughout. Model: subject 1, run 3, default engine (64 channels,
5-15 Hz, 2 s windows, ``train_stride`` 16), the one the potato tests use.

- ``dsp_gain``: amplitude gain of the engine's own chain (band-pass + derivative) for a
  sinusoid at each frequency, measured in steady state by running it through ``make_chain``.
- ``potato_cost``: seconds for the first 6000 samples of S001 run 12 through
  ``StreamEngine.process`` (32-sample chunks), plain and with ``engine.artifact`` on, measured
  alternately three times each (best of three) in this one process; and their ratio.
- ``log_distance``: the affine-invariant (Riemannian) distance of every 16th window of run 12
  to the training reference: mean and standard deviation of its log.
- ``flag_rates``: per subject, a model of runs 3+7 (same settings), the online potato with its
  defaults over every window of the un-injected runs 11 and 12 (fraction flagged after
  calibration), and over the same runs with blinks, EMG bursts and pops injected
  (``daemon.offline.inject``, seed = subject): the fraction of artifact windows (in-band
  SNR >= 1) flagged.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FREQS_HZ = (2.0, 5.0, 10.0, 20.0, 25.0, 60.0)


def dsp_gain(engine) -> dict[str, float]:
    from daemon.core.engine import make_chain

    fs, gains = engine.dsp.sfreq, {}
    t = np.arange(int(20 * fs)) / fs
    for f in FREQS_HZ:
        y = make_chain(engine, 1, fs).process(np.sin(2 * np.pi * f * t)[:, None])[:, 0]
        steady = y[len(y) // 2 :]
        gains[f"{f:g}"] = float(f"{np.sqrt(2) * steady.std():.2g}")
    return gains


def potato_cost(model, data: np.ndarray, sfreq: float) -> dict[str, float]:
    from daemon.config.adaptation import ArtifactConfig
    from daemon.core.engine import StreamEngine

    def once(enabled: bool) -> float:
        eng = StreamEngine(model, sfreq, artifact=ArtifactConfig(enabled=enabled))
        t0 = time.perf_counter()
        for i in range(0, len(data), 32):
            eng.process(data[i : i + 32])
        return time.perf_counter() - t0

    times = {"plain": [], "potato": []}
    for _ in range(3):  # alternate, so both see the same load on a shared machine
        times["plain"].append(once(False))
        times["potato"].append(once(True))
    plain, potato = min(times["plain"]), min(times["potato"])
    return {"samples": len(data), "channels": model.n_channels, "plain_s": round(plain, 2),
            "potato_s": round(potato, 2), "ratio": round(potato / plain, 2)}


def log_distance(model, data: np.ndarray, sfreq: float) -> dict[str, float]:
    from pyriemann.geometry.distance import distance_riemann

    from daemon.core.engine import batch_covariances

    covs, _ = batch_covariances(data, sfreq, model.engine, stride=16)
    logd = np.log(distance_riemann(covs, model.reference[None]))
    return {"windows": len(covs), "mean": round(float(logd.mean()), 3), "std": round(float(logd.std()), 3)}


def flag_rates(subject: int, data_path: str) -> dict:
    from daemon.config.adaptation import ArtifactConfig
    from daemon.core.adaptation import OnlinePotato
    from daemon.core.engine import batch_covariances
    from daemon.datasets import load_eegmmidb
    from daemon.offline.fitting import fit_model, labelled_from_cues
    from daemon.offline.inject import inband_snr, inject

    model = fit_model([labelled_from_cues(load_eegmmidb(subject, [r], data_path)[0]) for r in (3, 7)],
                      default_engine()).model
    cfg, eng = ArtifactConfig(), model.engine
    out = {}
    for run in (11, 12):
        rec = load_eegmmidb(subject, [run], data_path)[0]
        noisy, _ = inject(rec.data, rec.sfreq, rec.channels, kinds=("blink", "emg", "pop"), seed=subject)
        calib = round(cfg.calibration_s * eng.dsp.sfreq)
        flags = {}
        for name, x in (("clean", rec.data), ("injected", noisy)):
            covs, idx = batch_covariances(x, rec.sfreq, eng)
            pot = OnlinePotato(model.reference, model.channels, cfg.threshold, calib, cfg.rate)
            flags[name] = np.concatenate([pot.step(covs[i : i + 16]) for i in range(0, len(covs), 16)])
        live = np.arange(len(idx)) >= calib
        snr = inband_snr(rec.data, noisy, rec.sfreq, eng)[idx]
        art = live & (snr >= 1)
        out[f"run{run}"] = {"flagged_clean_run": round(float(flags["clean"][live].mean()), 3),
                            "artifact_windows": int(art.sum()),
                            "artifact_windows_flagged": round(float(flags["injected"][art].mean()), 3)}
    return out


def default_engine():
    from daemon.config import parse_config

    return parse_config({"engine": {"features": {"train_stride": 16}}}, {}).engine


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--subjects", default="1,2,3,4", help="subjects of flag_rates")
    ap.add_argument("--sections", default="dsp_gain,potato_cost,log_distance,flag_rates",
                    help="comma-separated sections to print (default all)")
    a = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from daemon.datasets import load_eegmmidb
    from daemon.offline.fitting import LabelledData, fit_model
    from daemon.offline.labelling import cue_labels

    with threadpool_limits(1):
        engine = default_engine()
        r3 = load_eegmmidb(1, [3], a.data)[0]
        labels, trials = cue_labels(r3.n_samples, r3.events, r3.sfreq)
        model = fit_model([LabelledData(r3.data, r3.sfreq, r3.channels, labels, trials)], engine).model
        r12 = load_eegmmidb(1, [12], a.data)[0]
        sections = set(a.sections.split(","))
        report: dict = {"threads": 1}
        if "dsp_gain" in sections:
            report["dsp_gain"] = dsp_gain(engine)
        if "potato_cost" in sections:
            report["potato_cost"] = potato_cost(model, r12.data[:6000], r12.sfreq)
        if "log_distance" in sections:
            report["log_distance"] = log_distance(model, r12.data, r12.sfreq)
        if "flag_rates" in sections:
            report["flag_rates"] = {s: flag_rates(int(s), a.data) for s in a.subjects.split(",")}
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
