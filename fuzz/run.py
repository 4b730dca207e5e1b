"""Coverage-guided fuzzing (atheris / libFuzzer) of every bus decoder, config and model loading.

    pip install -e '.[fuzz]'
    python fuzz/run.py                      # 100,000 inputs per target, prints one JSON report
    python fuzz/run.py --runs 20000 --targets chunk,decision

Each target (fuzz/targets.py) runs in its own process. An input is *rejected* when the decoder
raises its specified error (counted per kind); any other exception is a *crash*: counted per
signature (exception type and the innermost frame of our code), its first input saved under
``--out``, and fuzzing goes on so every target reaches its run count. Not part of the test run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _signature(exc: BaseException) -> str:
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if str(ROOT) in f.filename]
    where = f"{Path(frames[-1].filename).relative_to(ROOT)}:{frames[-1].lineno}" if frames else "?"
    return f"{type(exc).__name__} at {where}"


def child(target: str, runs: int, stats_path: Path, out: Path) -> None:
    import logging

    import atheris

    logging.disable(logging.CRITICAL)  # refusals are logged by design; counted here instead
    sys.path.insert(0, str(ROOT))
    with atheris.instrument_imports(include=["daemon", "adapters", "fuzz"]):
        from fuzz.targets import TARGETS
    fn = TARGETS[target]
    outcomes: Counter[str] = Counter()
    crashes: Counter[str] = Counter()
    state = {"n": 0, "t0": time.monotonic()}

    def dump() -> None:
        stats = {"target": target, "inputs": state["n"], "outcomes": dict(outcomes), "crashes": dict(crashes),
                 "seconds": round(time.monotonic() - state["t0"], 1)}
        tmp = stats_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(stats))
        tmp.replace(stats_path)

    def one(data: bytes) -> None:
        state["n"] += 1
        try:
            outcomes[fn(data)] += 1
        except Exception as exc:  # noqa: BLE001 - a crash: counted, its first input kept
            sig = _signature(exc)
            if sig not in crashes:
                out.mkdir(parents=True, exist_ok=True)
                (out / f"{target}-crash-{len(crashes)}.bin").write_bytes(data)
                (out / f"{target}-crash-{len(crashes)}.txt").write_text("".join(traceback.format_exception(exc)))
            crashes[sig] += 1
            outcomes["crash"] += 1
        if state["n"] % 2000 == 0 or state["n"] >= runs:
            dump()

    dump()
    atheris.Setup([sys.argv[0], f"-runs={runs}", "-max_len=4096", "-print_final_stats=0"], one)
    atheris.Fuzz()


def main() -> int:
    from fuzz.targets import TARGETS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100_000, help="inputs per target (default 100000)")
    ap.add_argument("--targets", default=",".join(TARGETS), help="comma-separated (default: all)")
    ap.add_argument("--out", default="fuzz-out", help="where crashing inputs are saved")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--stats", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.runs, Path(args.stats), Path(args.out))
        return 0
    report = {}
    for target in args.targets.split(","):
        stats_path = Path(args.out) / f"{target}.stats.json"
        stats_path.parent.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run([sys.executable, __file__, "--child", target, "--runs", str(args.runs),
                               "--stats", str(stats_path), "--out", args.out],
                              cwd=ROOT, capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": "0"})
        stats = json.loads(stats_path.read_text())
        stats["exit_code"] = proc.returncode
        if proc.returncode != 0:
            stats["stderr_tail"] = proc.stderr.strip().splitlines()[-5:]
        report[target] = stats
        print(f"{target}: {stats['inputs']} inputs, {len(stats['crashes'])} crash kinds "
              f"({sum(stats['crashes'].values())} inputs), {stats['seconds']} s", file=sys.stderr, flush=True)
    summary = {t: {"inputs": s["inputs"], "crashes": sum(s["crashes"].values())} for t, s in report.items()}
    print(json.dumps({"per_target": report, "summary": summary}, indent=1))
    ok = all(s["inputs"] >= args.runs and s["exit_code"] == 0 for s in report.values())
    return 0 if ok and not any(v["crashes"] for v in summary.values()) else 1


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
