"""``intentd demo``: the whole system in one command, on the embedded default.

One command, no hardware, no router to install: an in-process Zenoh router on loopback,
a synthetic EEG source with cues (or an EEGMMIDB replay with ``--dataset eegmmidb``), a
calibration that trains a model when none is given (synthetic: on the session's first
``--calibration-trials`` trials; the live part is the rest of that session, as in the study's
protocol; EEGMMIDB: ``intentd train``'s default model of runs 3 and 7, prior included, then a
replay of run 11), the daemon, and the MuJoCo robot adapter, all talking over real Zenoh sessions.
The daemon is its own process (``intentd run`` on ``--out``/daemon.yaml, its log in
``--out``/daemon.log), as it is deployed: the robot's real-time loop and the source share
this process, and the EEG processing runs beside them on the other core. Live decisions and
robot state are shown on stderr; at the end a summary (accuracy, latency, fetches, the
outcome metrics of the directives) is printed as JSON and written with a GIF/MP4 of the robot
and a plot of the probabilities against the cues. From the start it serves the operator's page
(``intentd monitor``'s, on ``monitor.port`` or a free port when that is taken) and prints its
address; ``--no-monitor`` turns it off.

The robot acts only on directives. ``--mode cued`` (the default, the study's online protocol):
the source publishes a ``go`` cue at each movement onset and the daemon answers each go cue
with one directive (a side, or none) from the evidence of ``decision.cue_span_s`` after it,
so nothing is fetched during rest by construction. The calibration is ``intentd train``'s
(:func:`daemon.offline.training.train_subject`) on a smaller grid: it learns the rest class
(two stages) and chooses the channels, band, cued span and rule by CV inside the calibration
trials. ``--mode self-paced``: the daemon commits whenever the evidence policy does. The demo's robot moves at 0.6 m/s (the default 0.3 m/s
fetch takes longer than one synthetic trial, so the arm would still be busy with one trial
when the next one asks).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=60.0, help="seconds of live streaming (default 60)")
    p.add_argument("--trials", type=int, default=None, help="stop after this many cued trials instead")
    p.add_argument("--out", default="demo-out", help="folder for summary.json, robot.gif, probabilities.png")
    p.add_argument("--model", default=None, help="a model artifact to use (default: calibrate one now)")
    p.add_argument("--dataset", choices=["synthetic", "eegmmidb"], default="synthetic", help="EEG source")
    p.add_argument("--data-path", default="../shared/data", help="EEGMMIDB root (with --dataset eegmmidb)")
    p.add_argument("--subject", type=int, default=1, help="EEGMMIDB subject (train runs 3,7; live run 11)")
    p.add_argument("--seed", type=int, default=7, help="seed of the synthetic EEG (its subject and session)")
    p.add_argument("--calibration-trials", type=int, default=30,
                   help="synthetic trials recorded for calibration before the live part (skipped, not trained on, "
                        "with --model)")
    p.add_argument("--record", default="robot.gif", help="robot video file name in --out ('' to skip)")
    p.add_argument("--config", default=None, help="config.yaml (the bus section is replaced by loopback)")
    p.add_argument("--quiet", action="store_true", help="no live display")
    p.add_argument("--no-monitor", action="store_true",
                   help="do not serve the operator's page (intentd monitor, on monitor.host:monitor.port)")
    p.add_argument("--mode", choices=["cued", "self-paced"], default="cued",
                   help="cued: one directive per go cue (the study's protocol); self-paced: a directive "
                        "whenever the decision policy commits")


# Windows are labelled by their newest sample and span 2 s: those ending in the first second
# after a cue mostly hold rest, those ending up to a second after the action still hold it.
LABEL_PRE_S, LABEL_POST_S = -1.0, 1.0
# EEGMMIDB replay: calibrated on the executed-movement runs 3 and 7, replayed on run 11.
CALIBRATION_RUNS = (3, 7)
# A fetch belongs to a trial when it starts between the trial's cue and LABEL_POST_S after its
# action period (the same span that labels its windows); one that starts elsewhere is a fetch
# during rest (false_fetches).
FINISH_S = 12.0  # at most this long after the live part for the last fetch to end
# The demo's robot: fast enough that one fetch fits in one synthetic trial (see the docstring).
DEMO_ROBOT = {"max_linear_speed_m_s": 0.6, "max_angular_speed_rad_s": 2.0,
              "attractor_gain": (6.0, 6.0, 6.0, 7.0, 7.0, 7.0), "grasp_close_s": 0.4, "release_s": 0.3,
              "cooldown_s": 0.5}



def _progress(label: str, frac: float) -> None:
    import daemon.progress as progress

    progress.step(label, frac)


@dataclass
class Observed:
    """What the demo saw on the bus, with its own receive times (wall clock)."""

    decisions: list[tuple[float, dict]] = field(default_factory=list)
    directives: list[tuple[float, dict]] = field(default_factory=list)
    markers: list[dict] = field(default_factory=list)
    robot: list[tuple[float, dict]] = field(default_factory=list)
    status: dict[str, tuple[float, dict]] = field(default_factory=dict)  # stream -> (received, last status)
    daemons: set[str] = field(default_factory=set)  # liveliness tokens seen (daemon ids)

    def keep_status(self, item) -> None:
        status = json.loads(item.payload)
        self.status[status["stream"]] = (item.received, status)


def record_calibration(gen, trials: int):
    """The first ``trials`` cued trials of a fresh ``gen`` as a recording (generated, not
    streamed); ``gen`` is left at the rest onset that follows them, where the live part starts."""
    if gen.position:
        raise ValueError("calibration records the start of a session: the generator has been read")
    scheduled = gen.schedule.covering(0)
    while len(scheduled) < trials + 1:
        scheduled = gen.schedule.covering(scheduled[-1].rest_onset + 1)
    return gen.generate(scheduled[trials].rest_onset)


# The calibration's search: `intentd train`'s, on one 2 s window and two label shifts, so that it
# takes seconds; channels, band, shift, C and gamma, the rest stage's band and the cued span and
# rule are all chosen by CV inside the calibration trials (daemon.offline.training.train_subject).
DEMO_SPACE = {"channel_sets": ("sensorimotor", "regions"), "windows": (320,), "shifts": (0.5, 1.0)}
# Cued answers come by the end of the movement (go + 3 s is the end of the synthetic action), so
# that the fetch starts inside the trial it answers.
DEMO_CUE_ENDS = (2.0, 2.5, 3.0)


def calibrate_synthetic(rec, engine_cfg, out: Path, cue_offset_s: float) -> Path:
    """Train on a calibration recording of synthetic EEG, left/right and clean rest, as
    ``intentd train`` does (grid search, two-stage model, decision levels and cued span by CV
    inside the calibration) on a smaller grid; write ``out/model.npz``.

    ``cue_offset_s``: the live cue (the go marker) relative to each left/right cue.
    """
    from daemon.core.model import save_model
    from daemon.offline.decision_search import PolicyGrid
    from daemon.offline.search import SearchSpace
    from daemon.offline.training import train_subject

    _progress("calibration: training", 0.1)
    n_trials = sum(e.label in ("left", "right") for e in rec.events)
    st = train_subject([rec], engine_cfg, SearchSpace(**DEMO_SPACE),
                       {"dataset": "synthetic", "subject": rec.subject, "trials": n_trials},
                       policy_grid=PolicyGrid(cue_ends=DEMO_CUE_ENDS), cue_offset_s=cue_offset_s)
    _progress("calibration: training", 1.0)
    path = out / "model.npz"
    save_model(st.result.model, path)
    return path


def calibrate_eegmmidb(data_path: str, subject: int, engine_cfg, out: Path) -> Path:
    """Train on the subject's runs 3 and 7 as ``intentd train --dataset eegmmidb --runs 3,7``
    does by default (grid search, rest stage, decision levels and cued span by CV, and the
    cross-subject prior of the other subjects under ``data_path``); write ``out/model.npz``."""
    from daemon.core.model import save_model
    from daemon.datasets import load_eegmmidb
    from daemon.offline.prior import eegmmidb_sources
    from daemon.offline.training import train_subject

    _progress("calibration: loading runs 3,7", 0.0)
    recordings = load_eegmmidb(subject, CALIBRATION_RUNS, data_path)
    prior = eegmmidb_sources(data_path, CALIBRATION_RUNS, exclude=subject)
    _progress("calibration: loading runs 3,7", 1.0)
    _progress("calibration: training", 0.1)
    st = train_subject(recordings, engine_cfg, None,
                       {"dataset": "eegmmidb", "subject": subject, "runs": list(CALIBRATION_RUNS)},
                       prior_sources=prior)
    _progress("calibration: training", 1.0)
    save_model(st.result.model, out / "model.npz")
    return out / "model.npz"


def trial_table(obs: Observed, t_end: float) -> list[dict]:
    """Cued trials (left/right markers) with the decisions that fell inside each."""
    cues = [m for m in obs.markers if m["label"] in ("left", "right")]
    rows = []
    for m in cues:
        start = m["t"] - LABEL_PRE_S
        stop = m["t"] + (m.get("duration") or 4.0) + LABEL_POST_S
        if stop > t_end:
            continue
        inside = [d for _, d in obs.decisions if start <= d["t_source"] < stop]
        probs = [d for d in inside if d["p_left"] is not None]
        votes = [d["label"] for d in inside if d["label"] != "none"]
        first = next((d for d in inside if d["label"] != "none"), None)
        # The trial's decision: the label the decision stage gave most often inside the trial.
        verdict = max(("left", "right"), key=votes.count) if votes else "none"
        rows.append({
            "cue": m["label"], "t": m["t"],
            "sample_correct": float(np.mean([(d["p_right"] > 0.5) == (m["label"] == "right") for d in probs]))
            if probs else None,
            "decision": verdict,
            "first_decision": first["label"] if first else "none",
            "latency_s": (first["t_source"] - m["t"]) if first else None,
        })
    return rows


def trial_of(cues: list[dict], t_wall: float) -> dict | None:
    """The left/right cue whose trial (cue to LABEL_POST_S after its action) holds ``t_wall``."""
    for m in cues:
        if m["t"] <= t_wall < m["t"] + (m.get("duration") or 4.0) + LABEL_POST_S:
            return m
    return None


def directive_outcomes(obs: Observed, t_start: float, t_end: float, mode: str) -> dict:
    """The outcome metrics (daemon.offline.outcomes) of the directives seen on the bus.

    Trials are the left/right cues that ended LABEL_POST_S before ``t_end``; in cued mode a trial's onset is
    its go cue (the cue its directive answers). Clean rest: from 2 s after a rest marker to the
    next cue.
    """
    from daemon.core.decision import Side
    from daemon.offline.outcomes import SETTLE_S, Event, OutcomeMode, Trial, outcomes

    marks = sorted(obs.markers, key=lambda m: m["t"])
    trials, rest = [], []
    for i, m in enumerate(marks):
        end = m["t"] + (m.get("duration") or 0.0)
        if m["label"] in ("left", "right") and end + LABEL_POST_S <= t_end:  # as trial_table counts them
            go = next((g["t"] for g in marks[i + 1:] if g["label"] == "go" and g["t"] < end), None)
            onset = go if mode == "cued" and go is not None else m["t"]
            trials.append(Trial(onset, end, Side(m["label"])))
        elif m["label"] == "rest":
            nxt = next((c["t"] for c in marks[i + 1:] if c["label"] in ("left", "right")), t_end)
            if min(nxt, t_end) > m["t"] + SETTLE_S:
                rest.append((m["t"] + SETTLE_S, min(nxt, t_end)))
    events = [Event(d["t_source"], Side(d["side"]), d.get("t_cue")) for _, d in obs.directives]
    out = outcomes(events, trials, rest, t_end - t_start,
                   OutcomeMode.CUED if mode == "cued" else OutcomeMode.SELF_PACED, (0.0, LABEL_POST_S))
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in out.items()}  # NaN -> null


def summarise(obs: Observed, fetches: list[dict], t_end: float,
              t_start: float | None = None, mode: str = "cued") -> dict:
    """The demo's figures; ``fetches`` are the robot's, matched to trials by their wall-clock start."""
    rows = trial_table(obs, t_end)
    lat = np.asarray([recv - d["t_source"] for recv, d in obs.decisions]) * 1e3
    decided = [r for r in rows if r["decision"] != "none"]
    cues = [m for m in obs.markers if m["label"] in ("left", "right")]

    fetch_rows = []
    for f in fetches:
        trial = trial_of(cues, f["t_start_wall"])
        fetch_rows.append({**{k: f[k] for k in ("side", "outcome", "grasp_error_m")},
                           "cue": trial["label"] if trial else None})
    sample = [r["sample_correct"] for r in rows if r["sample_correct"] is not None]
    t_start = obs.decisions[0][1]["t_source"] if t_start is None and obs.decisions else t_start
    return {
        "mode": mode,
        "trials": len(rows),
        "sample_accuracy": float(np.mean(sample)) if sample else None,
        "decision_accuracy": (sum(r["decision"] == r["cue"] for r in decided) / len(decided)) if decided else None,
        "decided_trials": len(decided),
        "decisions": len(obs.decisions),
        "directives": len(obs.directives),
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "fetches": len(fetch_rows),
        "fetched_correctly": sum(1 for f in fetch_rows if f["outcome"] == "delivered" and f["side"] == f["cue"]),
        "false_fetches": sum(1 for f in fetch_rows if f["cue"] is None),
        "outcomes": directive_outcomes(obs, t_start, t_end, mode) if t_start is not None else None,
        "fetch_detail": fetch_rows,
        "directive_detail": [d for _, d in obs.directives],
        "trial_detail": rows,
    }


def plot(obs: Observed, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not obs.decisions:
        return
    t0 = obs.decisions[0][1]["t_source"]
    t = np.array([d["t_source"] - t0 for _, d in obs.decisions])
    p = np.array([np.nan if d["p_right"] is None else d["p_right"] for _, d in obs.decisions])
    fig, ax = plt.subplots(figsize=(10, 3.2))
    for m in obs.markers:
        if m["label"] in ("left", "right"):
            ax.axvspan(m["t"] - t0, m["t"] - t0 + (m.get("duration") or 4.0),
                       color="tab:blue" if m["label"] == "left" else "tab:red", alpha=0.15)
    ax.plot(t, p, lw=0.8, color="k", label="p(right)")
    for lab, y, c in (("left", -0.05, "tab:blue"), ("right", 1.05, "tab:red")):
        tt = [d["t_source"] - t0 for _, d in obs.decisions if d["label"] == lab]
        ax.plot(tt, [y] * len(tt), "|", color=c, label=f"decision {lab}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("p(right)")
    ax.set_ylim(-0.1, 1.1)
    ax.set_title("intentd demo: probability vs cues (blue: left cue, red: right cue)")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


STREAM = DAEMON_ID = "demo"  # the one stream, and the daemon that serves it
READY_S = 60.0  # for the daemon process to start and declare its token


def start_daemon(cfg, out: Path) -> subprocess.Popen:
    """``intentd run`` on ``cfg`` (written to ``out``/daemon.yaml), logging to ``out``/daemon.log."""
    import yaml

    path = out / "daemon.yaml"
    path.write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
    with open(out / "daemon.log", "wb") as log_file:
        return subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", str(path)],
                                stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT)


def stop_daemon(proc: subprocess.Popen, out: Path, timeout: float = 10.0) -> None:
    """SIGTERM (the daemon's graceful stop), then SIGKILL after ``timeout``; a failed exit raises."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise RuntimeError(f"the daemon did not stop within {timeout} s of SIGTERM (see {out / 'daemon.log'})") from None
    if proc.returncode != 0:
        raise RuntimeError(f"the daemon exited with {proc.returncode}: {log_tail(out)}")


async def start_demo_monitor(cfg, session):
    """The operator's page on ``monitor.port``, or on any free port when that one is taken."""
    from daemon.monitor import start_monitor

    try:
        return await start_monitor(cfg, session)
    except OSError as exc:
        print(f"intentd demo: monitor port {cfg.monitor.port} unavailable ({exc.strerror or exc}); using a free one",
              file=sys.stderr)
        return await start_monitor(cfg.model_copy(update={"monitor": cfg.monitor.model_copy(update={"port": 0})}),
                                   session)


def log_tail(out: Path, n: int = 2000) -> str:
    try:
        return (out / "daemon.log").read_text(errors="replace")[-n:]
    except OSError:
        return "(no daemon.log)"


async def demo(args: argparse.Namespace) -> dict:
    from adapters.robot.adapter import RobotAdapter
    from adapters.sources.publisher import StreamPublisher
    from daemon.bus import (
        declare_loop_liveliness_subscriber,
        declare_loop_subscriber,
        free_port,
        open_session,
    )
    from daemon.config import BusConfig, load_config
    from daemon.wire.keys import daemon_token_key, status_key

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(args.config)
    port = free_port()
    bus = BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    router = open_session(BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    sessions = []
    stop_source = threading.Event()
    source_thread: threading.Thread | None = None
    daemon_proc: subprocess.Popen | None = None
    monitor = None
    try:
        if not args.no_monitor:  # first, so that the page can be opened while the calibration trains
            sessions.append(open_session(bus))
            monitor = await start_demo_monitor(base.model_copy(update={"bus": bus}), sessions[-1])
            print(f"intentd demo: the operator's page is at {monitor.url} (open it in a browser)", file=sys.stderr,
                  flush=True)
        # Calibration uses every 16th window: neighbours are near-duplicates (see docs/performance.md).
        calib = base.engine.model_copy(update={"features": base.engine.features.model_copy(update={"train_stride": 16})})
        gen = None
        if args.dataset == "synthetic":
            # As in the study: calibrate on the first trials of a session, then go live on the
            # rest of the same session (same synthetic subject, data the model has not seen).
            from adapters.sources.synthetic import SyntheticEEG

            gen = SyntheticEEG(seed=args.seed)
            _progress("calibration: recording", 0.0)
            calibration = record_calibration(gen, args.calibration_trials)
            _progress("calibration: recording", 1.0)
        # In a thread: the loop keeps serving the operator's page while the calibration trains.
        model_path = Path(args.model) if args.model else await asyncio.to_thread(
            lambda: calibrate_eegmmidb(args.data_path, args.subject, base.engine, out) if gen is None
            else calibrate_synthetic(calibration, calib, out, gen.config.movement_delay_s))
        cued = args.mode == "cued"
        # Cued: the synthetic source's go cues are the cues (its left/right markers instruct);
        # a replay has no go cues, so its left/right cues are.
        cue_markers = ["go"] if gen is not None else ["left", "right"]
        decision = base.engine.decision.model_copy(update={"mode": "cued" if cued else "self_paced"})
        cfg = base.model_copy(update={
            "bus": bus,
            # A small GIF without multisampling or shadows: OSMesa renders it ~10x faster.
            "robot": base.robot.model_copy(update={"record_fps": 10.0, "record_width": 320, "record_height": 240,
                                                   "record_antialias": 0, "record_shadows": False, **DEMO_ROBOT}),
            "service": base.service.model_copy(update={"default_model": str(model_path.resolve()),
                                                       "model_dir": str(out.resolve()),
                                                       "cue_markers": cue_markers, "daemon_id": DAEMON_ID,
                                                       "workers": 1}),
            "engine": base.engine.model_copy(update={"decision": decision}),
        })
        robot_z, src_z, obs_z = (open_session(bus) for _ in range(3))
        sessions += [robot_z, src_z, obs_z]
        loop = asyncio.get_running_loop()
        obs = Observed()
        prefix = cfg.bus.prefix
        token = daemon_token_key(prefix, DAEMON_ID)
        subs = [
            declare_loop_liveliness_subscriber(obs_z, token, loop,
                                               lambda r: obs.daemons.add(r.key) if r.kind == "put" else None),
            declare_loop_subscriber(obs_z, status_key(prefix, "*"), loop, obs.keep_status),
            declare_loop_subscriber(obs_z, f"{prefix}/*/decision", loop,
                                    lambda r: obs.decisions.append((r.received, json.loads(r.payload)))),
            declare_loop_subscriber(obs_z, f"{prefix}/*/directive", loop,
                                    lambda r: obs.directives.append((r.received, json.loads(r.payload)))),
            declare_loop_subscriber(obs_z, f"{prefix}/*/markers", loop,
                                    lambda r: obs.markers.append(json.loads(r.payload))),
            declare_loop_subscriber(obs_z, f"{prefix}/robot/state", loop,
                                    lambda r: obs.robot.append((r.received, json.loads(r.payload)))),
        ]
        daemon_proc = start_daemon(cfg, out)
        t_wait = time.monotonic()
        while not obs.daemons:
            if daemon_proc.poll() is not None:
                raise RuntimeError(f"the daemon exited with {daemon_proc.returncode}: {log_tail(out)}")
            if time.monotonic() - t_wait > READY_S:
                raise RuntimeError(f"no daemon token {token} after {READY_S} s: {log_tail(out)}")
            await asyncio.sleep(0.05)
        robot = RobotAdapter(cfg, robot_z, recorder=bool(args.record))
        stop = asyncio.Event()
        robot_task = asyncio.create_task(robot.run(stop))
        await asyncio.sleep(0.5)

        if args.dataset == "eegmmidb":
            from adapters.sources.replay import recording_stream_info, replay
            from daemon.datasets import load_eegmmidb

            rec = load_eegmmidb(args.subject, [11], args.data_path)[0]
            pub = StreamPublisher(src_z, prefix, recording_stream_info(rec, STREAM))

            def produce() -> None:
                replay(rec, pub, chunk=16, stop=stop_source)
        else:
            from adapters.sources.synthetic import stream_synthetic, synthetic_stream_info

            pub = StreamPublisher(src_z, prefix, synthetic_stream_info(gen, STREAM))

            def produce() -> None:
                stream_synthetic(gen, pub, chunk=16, stop=stop_source, go_cues=cued)

        source_thread = threading.Thread(target=produce, name="source", daemon=True)
        t_start = time.time()
        source_thread.start()
        last_show = 0.0
        shown = 0
        while True:
            await asyncio.sleep(0.1)
            now = time.time()
            n_trials = sum(1 for m in obs.markers if m["label"] in ("left", "right"))
            if now - t_start >= args.duration or (args.trials and n_trials > args.trials):
                break
            for _, d in obs.directives[shown:] if not args.quiet else ():
                cue = f" for cue {d['cue']}" if d.get("cue") else ""
                p = "-" if d["probability"] is None else f"{d['probability']:.2f}"
                print(f"t={now - t_start:6.1f}s DIRECTIVE {d['side']}{cue} (p={p}, evidence={d['evidence']:.2f})",
                      file=sys.stderr, flush=True)
            shown = len(obs.directives)
            if not args.quiet and now - last_show >= 0.5 and obs.decisions:
                last_show = now
                d = obs.decisions[-1][1]
                cue = next((m["label"] for m in reversed(obs.markers)), "-")
                r = obs.robot[-1][1] if obs.robot else {}
                p = f"{d['p_left']:.2f}/{d['p_right']:.2f}" if d["p_left"] is not None else "  -  /  -  "
                print(f"t={now - t_start:6.1f}s cue={cue:<5} decision={d['label']:<5} p(L/R)={p} "
                      f"votes={d['votes_left']:>2}/{d['votes_right']:<2} ({d['reason']:<15}) "
                      f"robot={r.get('task', '-')}->{r.get('target') or '-'}", file=sys.stderr, flush=True)
        t_end = time.time()  # the live part ends: trials and fetches are counted up to here
        # A fetch in progress finishes first (the stream keeps the daemon, so the robot, alive).
        while robot.sim.fetches and robot.sim.fetches[-1].t_done is None and time.time() < t_end + FINISH_S:
            await asyncio.sleep(0.1)
        stop_source.set()
        source_thread.join(timeout=5)
        # The daemon's account of the stream once the source is quiet: its next status message.
        t_quiet = time.time()
        while obs.status.get(STREAM, (0.0, None))[0] < t_quiet and time.time() < t_quiet + 3.0 / cfg.service.status_hz:
            await asyncio.sleep(0.05)
        stop.set()
        robot_summary = await asyncio.wait_for(robot_task, 10)
        await asyncio.to_thread(stop_daemon, daemon_proc, out)  # its wait must not block the loop
        for s in subs:
            s.undeclare()
        pub.close()
        fetches = [f for f in robot_summary["fetches"] if f["t_start_wall"] < t_end]
        summary = summarise(obs, fetches, t_end, t_start, args.mode)
        # Overruns: times the robot's real-time loop fell behind and skipped ahead (a stalled machine).
        summary.update(model=str(model_path), source=args.dataset, duration_s=t_end - t_start,
                       daemon_status=obs.status.get(STREAM, (0.0, None))[1], robot_overruns=robot_summary["overruns"])
        plot(obs, out / "probabilities.png")
        if args.record and robot.recorder is not None:
            try:
                summary["video"] = str(robot.recorder.save(out / args.record))
            except Exception as exc:  # no GL backend: the demo still succeeds, says why
                summary["video_error"] = (f"{type(exc).__name__}: {exc} (offscreen rendering needs OSMesa: "
                                          "apt-get install libosmesa6, or MUJOCO_GL=egl with libegl1)")
                print(f"intentd demo: video skipped: {summary['video_error']}", file=sys.stderr)
        summary["plot"] = str(out / "probabilities.png")
        summary["monitor"] = monitor.url if monitor is not None else None
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary
    finally:
        if monitor is not None:
            await monitor.close()
        stop_source.set()
        if source_thread is not None:
            source_thread.join(timeout=5)
        if daemon_proc is not None and daemon_proc.poll() is None:
            daemon_proc.kill()
            daemon_proc.wait()
        for z in sessions:
            z.close()
        router.close()


def run(args: argparse.Namespace) -> int:
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "osmesa")
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        summary = asyncio.run(demo(args))
    brief = {k: v for k, v in summary.items() if not k.endswith("_detail") and k != "daemon_status"}
    print(json.dumps(brief, indent=2))
    return 0 if summary["decisions"] > 0 else 1
