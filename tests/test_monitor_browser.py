"""The operator's page in a real browser: a synthetic source (one channel driven flat), the
daemon, the robot and ``intentd monitor`` run as processes on a loopback router; headless
Chromium loads the page and reads what it shows. Then the daemon is SIGKILLed and restarted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import yaml

from daemon.core.model import save_model
from tests.browser import chromium_missing, headless_chromium
from tests.conftest import free_port, stop_processes

pytestmark = pytest.mark.serial  # five processes and a browser, with deadlines of seconds

ROOT = Path(__file__).resolve().parents[1]
STREAM = "s1"
FLAT, CLEAN = "Fp1", "C3"
SEED = 3
MOTOR = ("FC3", "FC4", "C3", "Cz", "C4", "CP3", "CP4", "Pz")


def synthetic_model():
    """A small binary model of the synthetic subject the source streams (its first 12 trials)."""
    from adapters.sources.synthetic import SyntheticEEG
    from daemon.config import parse_config
    from daemon.datasets import Recording
    from daemon.offline.fitting import fit_model, labelled_from_cues

    gen = SyntheticEEG(seed=SEED)
    rec = gen.generate(gen.schedule.covering(0)[0].rest_onset + round(12 * 8.5 * gen.sfreq))
    cols = [rec.channels.index(c) for c in MOTOR]
    rec = Recording(rec.data[:, cols], rec.sfreq, list(MOTOR), rec.events, rec.subject, rec.source)
    engine = parse_config({"engine": {"features": {"train_stride": 16}}}, {}).engine
    return fit_model([labelled_from_cues(rec, -1.0, 1.0)], engine, {"dataset": "synthetic"}).model


def start(args: list[str], log: Path, **extra_env: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"), **extra_env}
    with open(log, "ab") as out:
        return subprocess.Popen([sys.executable, "-m", "daemon", *args], stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, cwd=ROOT)


def wait_for(what: str, check, timeout: float, every: float = 0.1, logs: tuple[Path, ...] = ()):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(every)
    tails = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}" for p in logs if p.exists())
    raise AssertionError(f"{what}: not within {timeout} s\n{tails}")


def snapshot(url: str) -> dict:
    with urllib.request.urlopen(url + "snapshot.json", timeout=2) as r:
        return json.loads(r.read())


PAGE = """
const s = document.querySelector('.stream[data-stream="STREAM"]');
if (!s) return null;
const cell = (c) => { const e = s.querySelector('.chan[data-channel="' + c + '"]'); return e ? e.className : null; };
const cv = s.querySelector('canvas.trace');
return {served: s.querySelector('.served-by').textContent, points: Number(cv.dataset.points),
        p_right: cv.dataset.pRight, directives: s.querySelectorAll('.events li.directive').length,
        phase: document.querySelector('#robot-phase').textContent, flat: cell('FLAT'), clean: cell('CLEAN'),
        conn: document.querySelector('#conn').textContent};
""".replace("STREAM", STREAM).replace("FLAT", FLAT).replace("CLEAN", CLEAN)


@pytest.fixture
def system(tmp_path, endpoint):
    if why := chromium_missing():
        pytest.skip(why)
    save_model(synthetic_model(), tmp_path / f"{STREAM}.npz")
    cfg = {
        "bus": {"mode": "client", "connect": [endpoint], "multicast_scouting": False},
        "service": {"model_dir": str(tmp_path), "daemon_id": "d1", "cue_markers": ["go"]},
        "engine": {"decision": {"mode": "cued"}},
        "monitor": {"port": free_port()},
    }
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    logs = {name: tmp_path / f"{name}.log" for name in ("daemon", "robot", "monitor", "source", "daemon2")}
    procs = {
        "monitor": start(["monitor", "--config", str(path)], logs["monitor"]),
        "daemon": start(["run", "--config", str(path)], logs["daemon"]),
        "robot": start(["robot", "--config", str(path), "--log-level", "warning"], logs["robot"]),
        "source": start(["synth", "--config", str(path), "--stream", STREAM, "--seed", str(SEED), "--go-cues",
                         "--flat", FLAT, "--rest", "2", "2.5", "--action", "3"], logs["source"]),
    }
    try:
        yield path, procs, logs
    finally:
        stop_processes(procs.values())


def test_the_page_shows_stream_decoder_directives_robot_and_quality(system, tmp_path):
    path, procs, logs = system
    every_log = tuple(logs.values())
    url = wait_for("monitor URL", lambda: next((line.split(": ", 1)[1] for line in logs["monitor"].read_text().splitlines()
                                                if line.startswith("intentd monitor: http")), None), 30, logs=every_log)
    # The system is up (decisions and robot states reach the monitor) before the page is loaded.
    wait_for("decisions and robot state on the monitor",
             lambda: (s := snapshot(url))["robot"] and s["streams"].get(STREAM, {}).get("decision"), 60,
             every=0.5, logs=every_log)
    with headless_chromium() as browser:
        browser.get(url)
        t0 = time.monotonic()
        seen_p = set()

        def shown():
            page = browser.execute_script(PAGE)
            if page and page["p_right"]:
                seen_p.add(float(page["p_right"]))
            ok = (page and page["served"] == "served by d1" and page["points"] > 10
                  and len(seen_p) >= 3 and max(seen_p) - min(seen_p) > 0.05
                  and page["directives"] >= 1 and page["phase"] not in ("", "-")
                  and "bad" in (page["flat"] or "") and "good" in (page["clean"] or ""))
            return page if ok else None

        page = wait_for(f"the page showing everything (last: {browser.execute_script(PAGE)})", shown, 10.0,
                        every=0.2, logs=every_log)
        assert time.monotonic() - t0 < 10.0
        assert page["conn"] == "live"
        browser.save_screenshot(str(tmp_path / "monitor.png"))
        if out := os.environ.get("INTENTD_MONITOR_SCREENSHOT"):  # docs/operator.md's picture
            browser.save_screenshot(out)
        # The daemon dies: the stream shows "no daemon" within 2 s; restarted, it is served again.
        procs["daemon"].send_signal(signal.SIGKILL)
        procs["daemon"].wait(5)
        t_kill = time.monotonic()
        wait_for("no daemon shown", lambda: (p := browser.execute_script(PAGE)) and p["served"] == "no daemon", 2.0,
                 every=0.05, logs=every_log)
        assert time.monotonic() - t_kill < 2.0
        points_before = browser.execute_script(PAGE)["points"]
        procs["daemon"] = start(["run", "--config", str(path)], logs["daemon"])
        wait_for("served again after the restart",
                 lambda: (p := browser.execute_script(PAGE)) and p["served"] == "served by d1", 30, logs=every_log)
        events = browser.execute_script(
            "return [...document.querySelectorAll('.stream .events li.service')].map(e => e.textContent)")
        assert any("no daemon" in e for e in events) and any("served by d1" in e for e in events), events
        wait_for("decisions again", lambda: browser.execute_script(PAGE)["points"] != points_before, 15,
                 logs=every_log)
        # The monitor restarts: the open page says so, reconnects by itself and shows the stream again.
        procs["monitor"].send_signal(signal.SIGTERM)
        assert procs["monitor"].wait(10) == 0
        wait_for("the page noticing", lambda: browser.execute_script(PAGE)["conn"] == "reconnecting", 5,
                 logs=every_log)
        procs["monitor"] = start(["monitor", "--config", str(path)], logs["monitor"])
        wait_for("the page live again with the stream",
                 lambda: (p := browser.execute_script(PAGE)) and p["conn"] == "live" and p["points"] > 0
                 and p["served"] == "served by d1", 30, logs=every_log)
        # A second daemon joins; the one serving the stream is SIGKILLed: the survivor takes it.
        procs["daemon2"] = start(["run", "--config", str(path)], logs["daemon2"], INTENTD__SERVICE__DAEMON_ID="d2")
        sees = "return [...document.querySelectorAll('#daemons li')].map(e => e.textContent)"
        wait_for("both daemons seeing each other",
                 lambda: sum("(sees 2)" in d for d in browser.execute_script(sees)) == 2, 30, logs=every_log)
        time.sleep(1.5)  # a hand-over the join caused has settled
        owner = browser.execute_script(PAGE)["served"].removeprefix("served by ")
        assert owner in ("d1", "d2"), owner
        survivor = "d2" if owner == "d1" else "d1"
        procs["daemon" if owner == "d1" else "daemon2"].send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        wait_for(f"{owner} no longer shown serving", lambda: browser.execute_script(PAGE)["served"] != f"served by {owner}",
                 2.0, every=0.05, logs=every_log)
        wait_for(f"served by the survivor {survivor}",
                 lambda: browser.execute_script(PAGE)["served"] == f"served by {survivor}", 10, logs=every_log)
        print(f"hand-over to the survivor shown {time.monotonic() - t_kill:.2f} s after the SIGKILL")
    for name in ("monitor", "robot", "source"):
        assert procs[name].poll() is None, f"{name} exited: {logs[name].read_text()[-2000:]}"
