"""Property-based tests (hypothesis): the short version of fuzz/run.py in the default run.

Every decoder that reads bytes from the bus, the robot's safety gate, config and model loading
take arbitrary input and either accept it or raise their one specified error (counted by kind);
anything else fails. The long coverage-guided run (atheris, >= 100k inputs per target) is
``python fuzz/run.py``. Its two findings (non-UTF-8 config, forged model metadata) are regression tests.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from daemon.config import ConfigError, load_config
from daemon.core.model import ArtifactError, load_model
from daemon.wire import Decision, WireError, decode_chunk, decode_json, encode_chunk
from fuzz.targets import TARGETS

FAST = ["chunk", "info", "marker", "decision", "directive", "estop", "robot_state", "status", "calibration", "robot_commands", "monitor"]
SLOW = ["config", "config_bytes", "model_file", "model_registry"]  # a file per input


def _fuzz(name: str, examples: int) -> Counter[str]:
    """Outcomes of ``examples`` generated inputs to one target; anything but acceptance or the
    specified rejection raises (TARGETS[name] lets it through)."""
    outcomes: Counter[str] = Counter()

    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(data=st.binary(max_size=600))
    def run(data: bytes) -> None:
        outcome = TARGETS[name](data)
        assert outcome == "ok" or outcome.startswith("rejected:"), outcome
        outcomes[outcome] += 1

    run()
    return outcomes


def _both_sides(name: str, c: Counter[str]) -> None:
    """The generated inputs reach both sides of the decoder (so the run is not vacuous)."""
    rejected = sum(v for k, v in c.items() if k.startswith("rejected:"))
    print(name, dict(c))
    assert c["ok"] > 0 and rejected > 0, (name, dict(c))


def test_the_safety_gates_outcome_depends_on_its_input_alone():
    """The robot's safety gate is stateful (it refuses a directive id it has seen); its target
    gives each input a new one, so an input has the same outcome however often and after
    whatever it comes (a finding replays from its own bytes)."""
    # A fresh, valid directive: kind 2, fields kept, ``daemon`` dropped (no liveliness token
    # needed), published now. A gate kept across inputs refuses it the second time (repeated id).
    directive = bytes([2, 1, *[0] * 15, 1, 0, 128])
    rng = np.random.default_rng(0)
    inputs = [directive, directive, *(rng.bytes(int(rng.integers(0, 200))) for _ in range(300)), directive]
    first = [TARGETS["robot_commands"](x) for x in inputs]
    again = [TARGETS["robot_commands"](x) for x in reversed(inputs)][::-1]
    assert first == again
    assert first[0] == first[1] == first[-1] == "ok"
    assert any(o.startswith("rejected:") for o in first)


@pytest.mark.parametrize("name", FAST)
def test_bus_decoders_never_crash(name):
    _both_sides(name, _fuzz(name, 400))


@pytest.mark.parametrize("name", SLOW)
def test_config_and_model_loading_never_crash(name):
    _both_sides(name, _fuzz(name, 120))


def test_every_target_is_fuzzed():
    assert sorted(FAST + SLOW) == sorted(TARGETS)


@settings(max_examples=200, deadline=None)
@given(
    arr=hnp.arrays(st.sampled_from(["<f4", "<f8", "<i2", "<i4"]), hnp.array_shapes(min_dims=2, max_dims=2, max_side=40)),
    seq=st.integers(0, 2**64 - 1), t0=st.floats(allow_nan=False, allow_infinity=False),
    desc=st.integers(0, 2**32 - 1),
)
def test_chunk_round_trip(arr, seq, t0, desc):
    dtype = {"<f4": "float32", "<f8": "float64", "<i2": "int16", "<i4": "int32"}[arr.dtype.str]
    payload = encode_chunk(arr, seq, t0, desc, dtype)
    c = decode_chunk(payload)
    assert (c.seq, c.t0, c.desc_id) == (seq, t0, desc)
    np.testing.assert_array_equal(c.data, arr)
    for cut in (1, 7, len(payload) - 33):  # every truncation is a typed rejection
        with pytest.raises(WireError):
            decode_chunk(payload[: len(payload) - max(1, cut)])


@settings(max_examples=200, deadline=None)
@given(p=st.floats(0, 1), label=st.sampled_from(["left", "right", "none"]), seq=st.integers(0, 2**63),
       t=st.floats(-1e12, 1e12), extra=st.dictionaries(st.text(max_size=8), st.integers(), max_size=3))
def test_decision_round_trip_and_unknown_fields(p, label, seq, t, extra):
    d = Decision(stream="s", label=label, p_left=p, p_right=1.0 - p, reason="ok", votes_left=1, votes_right=2,
                 seq=seq, t_source=t, t_published=t)
    obj = {**extra, **json.loads(d.encode())}
    assert decode_json(json.dumps(obj).encode(), Decision) == d


# -- regressions of the fuzz findings (fixed in daemon/config and daemon/core/model) ------------------

def test_non_utf8_config_is_a_config_error(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_bytes(b"\xff\xfe bus: {}")
    with pytest.raises(ConfigError):
        load_config(p, {})


def test_forged_model_with_numeric_channels_is_an_artifact_error(tmp_path):
    from daemon.core.model.artifact import _content_id, _sha
    from fuzz.targets import _npz, good_model_arrays

    good = good_model_arrays()
    meta = json.loads(good["__meta__"].tobytes())
    meta.pop("model_id")
    meta["channels"] = 5
    arrays = {k: v for k, v in good.items() if k != "__meta__"}
    meta["arrays"] = {k: {"shape": list(a.shape), "dtype": a.dtype.str, "sha256": _sha(a)} for k, a in arrays.items()}
    meta["model_id"] = _content_id(meta, arrays)
    (tmp_path / "m.npz").write_bytes(_npz({"__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays}))

    with pytest.raises(ArtifactError):
        load_model(tmp_path / "m.npz")


def test_model_file_with_unsupported_zip_version_is_an_artifact_error(tmp_path):
    from fuzz.targets import _npz, good_model_arrays

    raw = bytearray(_npz(good_model_arrays()))
    i = raw.index(b"PK\x01\x02")  # first central directory entry: "version needed" at +6
    raw[i + 6 : i + 8] = (64).to_bytes(2, "little")  # zip 6.4 > what zipfile supports
    (tmp_path / "z.npz").write_bytes(bytes(raw))
    with pytest.raises(ArtifactError):
        load_model(tmp_path / "z.npz")


def test_model_file_with_an_encrypted_entry_is_an_artifact_error(tmp_path):
    """Found by fuzz/run.py (4 of 100,000 inputs): zipfile raises RuntimeError for an entry
    flagged encrypted."""
    from fuzz.targets import _npz, good_model_arrays

    raw = bytearray(_npz(good_model_arrays()))
    i = raw.index(b"PK\x01\x02")  # first central directory entry: general-purpose flags at +8
    raw[i + 8] |= 0x01  # bit 0: encrypted
    (tmp_path / "e.npz").write_bytes(bytes(raw))
    with pytest.raises(ArtifactError, match="encrypted"):
        load_model(tmp_path / "e.npz")
