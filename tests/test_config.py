import subprocess
import sys
from pathlib import Path

import pytest

from daemon.config import ConfigError, IntentdConfig, load_config, parse_config
from daemon.config.reference import render_markdown, render_yaml

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_config_yaml_is_the_documented_default():
    assert (ROOT / "config.yaml").read_text() == render_yaml(), (
        "config.yaml is stale: regenerate with `python -m daemon.config.reference yaml > config.yaml`"
    )
    assert load_config(ROOT / "config.yaml", {}) == IntentdConfig()


def test_every_key_has_a_description():
    for line in render_markdown().splitlines()[2:]:
        assert not line.rstrip().endswith("|  |"), f"undocumented key: {line}"


@pytest.mark.parametrize(
    "tree, words",
    [
        ({"engine": {"dsp": {"band": [5, 100]}}}, ["engine.dsp", "band"]),
        ({"engine": {"decision": {"threshold": 1.5}}}, ["engine.decision.threshold", "less than or equal"]),
        ({"bus": {"mode": "broker"}}, ["bus.mode"]),
        ({"service": {"bogus": 1}}, ["service.bogus", "unknown key"]),
        ({"engine": {"features": {"window": "long"}}}, ["engine.features.window"]),
    ],
)
def test_bad_values_are_refused_naming_the_key(tree, words):
    with pytest.raises(ConfigError) as ei:
        parse_config(tree, {})
    for w in words:
        assert w in str(ei.value)


def test_environment_overrides():
    env = {"INTENTD__BUS__CONNECT": '["tcp/10.0.0.1:7447"]', "INTENTD__BUS__MODE": "client",
           "INTENTD__ENGINE__DECISION__QUEUE": "5"}
    cfg = parse_config({}, env)
    assert cfg.bus.connect == ["tcp/10.0.0.1:7447"] and cfg.bus.mode == "client"
    assert cfg.engine.decision.queue == 5
    with pytest.raises(ConfigError, match="bus.mode"):
        parse_config({}, {"INTENTD__BUS__MODE": "nope"})


def test_check_config_command(tmp_path):
    good = subprocess.run([sys.executable, "-m", "daemon", "check-config", str(ROOT / "config.yaml")],
                          capture_output=True, text=True)
    assert good.returncode == 0 and "valid" in good.stdout
    (tmp_path / "bad.yaml").write_text("engine:\n  decision:\n    queue: 0\n")
    bad = subprocess.run([sys.executable, "-m", "daemon", "check-config", str(tmp_path / "bad.yaml")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "engine.decision.queue" in bad.stderr
    (tmp_path / "junk.yaml").write_text("- just\n- a list\n")
    assert "mapping" in str(pytest.raises(ConfigError, load_config, tmp_path / "junk.yaml").value)


def test_readme_configuration_reference_is_current():
    text = (ROOT / "README.md").read_text()
    start = text.index("<!-- config-reference:start -->\n") + len("<!-- config-reference:start -->\n")
    end = text.index("<!-- config-reference:end -->")
    assert text[start:end] == render_markdown(), "README config reference is stale"


def test_readme_first_commands_are_the_ci_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    block = lines[lines.index("```sh") + 1 : lines.index("```sh") + 3]
    assert block[0].endswith("intentd demo --duration 60") and "pip install -e ." in block[0]
    assert block[1] in (ROOT / ".ci" / "run").read_text()
