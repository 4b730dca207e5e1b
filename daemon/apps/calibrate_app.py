"""``intentd calibrate``: a new person calibrated in one command.

It records ``--trials`` cued trials of a live stream (``intentd record``'s recorder), with
the cues published by this command (``--cues protocol``, as ``intentd protocol``) or taken from
the source (``--cues source``: a source that runs its own protocol, such as ``intentd synth``).
Then it trains as ``intentd train`` does (the same grid search, rest stage and decision levels
by CV, with a progress bar) and writes ``<service.model_dir>/<stream>.npz`` atomically: the
running daemon serves it within ``service.model_poll_s``, without a restart. At the end it
prints the CV accuracy, the chosen settings and the outcome metrics CV expects. Its progress
and result go on ``<prefix>/<stream>/calibration`` too, which the operator's page shows.
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

from daemon.apps.train_app import add_search_arguments, train_grid

POST_S = 1.5  # EEG kept after the last trial's action ends (its labelled span reaches 1 s past it)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stream", required=True, help="the live stream to calibrate (its model is <model_dir>/<stream>.npz)")
    p.add_argument("--trials", type=int, default=40, help="left/right trials to record (default 40)")
    p.add_argument("--cues", choices=["protocol", "source"], default="protocol",
                   help="protocol: this command publishes the cues (intentd protocol's); source: the source "
                        "publishes its own (intentd synth)")
    p.add_argument("--preset", choices=["study", "robot"], default="study",
                   help="--cues protocol: study 5 s rest + 5 s action; robot 2 s + 2 s")
    p.add_argument("--rest", type=float, help="--cues protocol: rest period in s (overrides the preset)")
    p.add_argument("--action", type=float, help="--cues protocol: action period in s (overrides the preset)")
    p.add_argument("--jitter", type=float, default=1.0, help="--cues protocol: random extra rest up to S s")
    p.add_argument("--go-after", type=float, default=None, metavar="S",
                   help="--cues protocol: also a go cue S s after each left/right cue (decision.mode cued)")
    p.add_argument("--seed", type=int, help="--cues protocol: seed of the order")
    p.add_argument("--recording", metavar="DIR",
                   help="where the recording goes (default <model_dir>/calibration/<stream>-<UTC time>)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up when the trials are not recorded within S s (default: 30 s per trial)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint (adds)")
    p.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh mode (overrides the config)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--config", metavar="PATH", help="config.yaml (bus, engine and service.model_dir)")
    add_search_arguments(p)


class Progress:
    """What the bus shows of the session: the newest chunk's time, the left/right cues seen.

    The callbacks only parse a header or a small JSON and append (never block)."""

    def __init__(self) -> None:
        self.newest_t0: float | None = None
        self.trials: list[tuple[float, float]] = []  # (t, duration) of each left/right cue
        self._lock = threading.Lock()

    def on_eeg(self, sample) -> None:
        from daemon.wire.eeg import HEADER

        raw = sample.payload.to_bytes()
        if len(raw) >= HEADER.size:
            with self._lock:
                t0 = struct.unpack_from("<d", raw, 24)[0]
                self.newest_t0 = t0 if self.newest_t0 is None else max(self.newest_t0, t0)

    def on_marker(self, sample) -> None:
        from daemon.wire import Marker, WireError, decode_json

        try:
            m = decode_json(sample.payload.to_bytes(), Marker)
        except WireError:
            return  # the recorder counts it
        if m.label in ("left", "right"):
            with self._lock:
                self.trials.append((m.t, m.duration or 0.0))

    def done(self, n: int) -> int:
        """Trials recorded completely (their action and POST_S after it, on the chunks' clock)."""
        with self._lock:
            if self.newest_t0 is None:
                return 0
            return sum(1 for t, d in self.trials[:n] if t + d + POST_S <= self.newest_t0)


def publish_cues(session, key: str, cues, stop: threading.Event) -> None:
    """The protocol's cues as markers at their times (``intentd protocol``'s loop, without sound)."""
    from daemon.wire import Marker

    pub = session.declare_publisher(key)
    try:
        start = time.monotonic()
        for cue in cues:
            if stop.wait(max(0.0, start + cue.at - time.monotonic())):
                return
            pub.put(Marker(label=cue.label, t=time.time(), duration=cue.duration).encode())
        stop.wait(max(0.0, start + cues[-1].at + cues[-1].duration - time.monotonic()))
        pub.put(Marker(label="rest", t=time.time(), duration=0.0).encode())
    finally:
        pub.undeclare()


class Announcer:
    """Puts :class:`~daemon.wire.Calibration` messages on ``<prefix>/<stream>/calibration``."""

    def __init__(self, session, prefix: str, stream: str, trials: int) -> None:
        from daemon.wire.keys import calibration_key

        self.session, self.key, self.stream, self.trials = session, calibration_key(prefix, stream), stream, trials
        self.last: tuple | None = None

    def __call__(self, state: str, done: int, **result) -> None:
        from daemon.wire import Calibration

        if (state, done) == self.last and not result:
            return
        self.last = (state, done)
        msg = Calibration(stream=self.stream, state=state, trials_done=done, trials=self.trials, t=time.time(),
                          **result)
        try:
            self.session.put(self.key, msg.encode())
        except Exception as exc:  # noqa: BLE001 - the page's copy is a courtesy; the calibration goes on
            print(f"intentd calibrate: could not publish the progress: {exc}", file=sys.stderr)


def record(args: argparse.Namespace, session, bus, out: Path, announce: Announcer) -> Path:
    """Record ``args.trials`` trials of the stream into ``out``; returns ``out``."""
    import daemon.progress as progress
    from daemon.offline.protocol import PRESETS, schedule
    from daemon.offline.recorder import Recorder
    from daemon.wire.keys import eeg_key, markers_key

    cues = None
    if args.cues == "protocol":
        rest, action = PRESETS[args.preset]
        cues = schedule(args.trials, args.rest if args.rest is not None else rest,
                        args.action if args.action is not None else action, args.seed, args.jitter, args.go_after)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    timeout = args.timeout if args.timeout is not None else 30.0 * args.trials
    watch = Progress()
    subs = [session.declare_subscriber(eeg_key(bus.prefix, args.stream), watch.on_eeg),
            session.declare_subscriber(markers_key(bus.prefix, args.stream), watch.on_marker)]
    rec = Recorder(session, bus.prefix, args.stream, out)
    cue_thread = None
    if cues is not None:
        cue_thread = threading.Thread(target=publish_cues, daemon=True,
                                      args=(session, markers_key(bus.prefix, args.stream), cues, stop))
        cue_thread.start()
    print(f"intentd calibrate: recording {args.trials} trials of {bus.prefix}/{args.stream} into {out}"
          f" ({'cues published here' if cues is not None else 'cues from the source'})", file=sys.stderr)
    deadline = time.monotonic() + timeout
    try:
        while not stop.is_set() and not rec.failed:
            done = watch.done(args.trials)
            progress.step("calibration: recording trials", done / args.trials)
            announce("recording", min(done, args.trials))
            if done >= args.trials:
                break
            if time.monotonic() > deadline:
                raise SystemExit(f"intentd calibrate: error: {done} of {args.trials} trials recorded in "
                                 f"{timeout:g} s (no EEG on {eeg_key(bus.prefix, args.stream)}, or no "
                                 f"left/right cues on {markers_key(bus.prefix, args.stream)}?)")
            stop.wait(0.2)
    finally:
        stop.set()
        if cue_thread is not None:
            cue_thread.join(5)
        for s in subs:
            s.undeclare()
        rec.close()
    if rec.error:
        raise SystemExit(f"intentd calibrate: error: {rec.error}")
    if watch.done(args.trials) < args.trials:
        raise SystemExit(f"intentd calibrate: stopped after {watch.done(args.trials)} of {args.trials} trials")
    print(f"recorded {rec.samples} samples, {rec.markers} markers", file=sys.stderr)
    return out


def summary(model, path: Path, model_id: str, trials: int, seconds: float) -> dict:
    """What the model's provenance says CV expects of it."""
    prov = model.provenance
    best = prov.get("search", {}).get("best", {})
    ds = prov.get("decision_search") or {}
    decision = model.engine.decision
    span = ds.get("cue_span_s")
    cued = next((c["cv_directive_accuracy"] for c in ds.get("cue_spans", []) if c["span_s"] == span), None)
    study = next((c["cv_decision_accuracy"] for c in ds.get("thresholds", []) if c["threshold"] == ds.get("threshold")),
                 None)
    return {
        "model": str(path), "model_id": model_id, "trials": trials, "train_seconds": round(seconds, 1),
        "cv_accuracy": best.get("cv_accuracy"),
        "settings": {**{k: best.get(k) for k in ("channels", "window", "band", "shift_s", "C", "gamma")},
                     "rest_stage": model.rest is not None, "threshold": decision.threshold,
                     "cue_span_s": None if decision.cue_span_s is None else list(decision.cue_span_s),
                     "cue_rule": decision.cue_rule},
        "expected": {
            "cued_directive_accuracy": cued,
            "self_paced_directive_accuracy": (ds.get("best") or {}).get("cv_directive_accuracy"),
            "self_paced_false_directives_per_min": (ds.get("best") or {}).get("cv_false_directives_per_min"),
            "study_decision_accuracy": study,
        },
    }


def run(args: argparse.Namespace) -> int:
    from threadpoolctl import threadpool_limits

    from daemon.bus import open_session
    from daemon.config import ConfigError, load_config
    from daemon.core.model import save_model
    from daemon.offline.recorder import load_recording

    if args.trials < 2:
        print("intentd calibrate: error: --trials must be >= 2 (one per side at least)", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"intentd: {exc}", file=sys.stderr)
        return 2
    base = Path(args.config).resolve().parent if args.config else Path.cwd()  # as the daemon resolves it
    model_dir = Path(cfg.service.model_dir)
    model_dir = model_dir if model_dir.is_absolute() else base / model_dir
    target = model_dir / f"{args.stream}.npz"
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.recording) if args.recording else model_dir / "calibration" / f"{args.stream}-{stamp}"
    try:
        model_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"intentd calibrate: error: {model_dir}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    bus = cfg.bus.with_overrides(args.connect, args.mode)
    session = open_session(bus)
    announce = Announcer(session, bus.prefix, args.stream, args.trials)
    try:
        try:
            record(args, session, bus, out, announce)
            recording = load_recording(out)
            n = sum(e.label in ("left", "right") for e in recording.events)
            print(f"training on {n} trials ({recording.n_samples / recording.sfreq:.0f} s of "
                  f"{len(recording.channels)} channels)", file=sys.stderr)
            announce("training", args.trials)
            prov = {"dataset": "recording", "subject": recording.subject, "source": str(out), "calibration": True}
            t0 = time.perf_counter()
            with threadpool_limits(1):
                st = train_grid([recording], cfg.engine, args, prov)
            model_id = save_model(st.result.model, target)  # a temporary file, then os.replace: atomic
        except (SystemExit, Exception) as exc:
            announce("failed", announce.last[1] if announce.last else 0, error=str(exc)[:1000] or type(exc).__name__)
            raise
        result = summary(st.result.model, target, model_id, n, time.perf_counter() - t0)
        announce("done", args.trials, model_id=model_id, cv_accuracy=result["cv_accuracy"],
                 settings=result["settings"], expected=result["expected"])
    finally:
        session.close()
    Path(str(target) + ".report.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    exp = result["expected"]
    print(f"intentd calibrate: wrote {target} ({model_id[:19]}): CV accuracy {_f(result['cv_accuracy'])}, expected "
          f"cued directive accuracy {_f(exp['cued_directive_accuracy'])}, self-paced "
          f"{_f(exp['self_paced_directive_accuracy'])} at {_f(exp['self_paced_false_directives_per_min'])} false "
          "directives/min; a daemon serving this stream picks it up within service.model_poll_s", file=sys.stderr)
    return 0


def _f(x) -> str:
    return "-" if x is None else f"{x:.2f}"
