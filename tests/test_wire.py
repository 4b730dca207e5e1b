import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.wire import (
    Decision,
    Directive,
    EStop,
    Marker,
    StreamInfo,
    WireError,
    decode_chunk,
    decode_json,
    encode_chunk,
)
from daemon.wire.keys import directive_key, stream_of


@given(st.binary(max_size=512))
@settings(max_examples=300, deadline=None)
def test_chunk_decoder_never_crashes(data):
    try:
        c = decode_chunk(data)
        assert c.data.shape == (c.n_samples, c.n_channels)
    except WireError as exc:
        assert exc.kind in {"malformed", "version", "size"}


@given(st.binary(max_size=256) | st.text(max_size=256).map(str.encode))
@settings(max_examples=300, deadline=None)
def test_json_decoders_never_crash(data):
    for model in (StreamInfo, Marker, Decision, Directive, EStop):
        try:
            decode_json(data, model)
        except WireError as exc:
            assert exc.kind in {"malformed", "version", "type", "value", "size"}


@pytest.mark.parametrize("dtype", ["float32", "float64", "int16", "int32"])
def test_chunk_round_trip(dtype):
    x = (np.arange(12).reshape(4, 3) * 3).astype(np.float64)
    c = decode_chunk(encode_chunk(x, 77, 12.5, 3, dtype))
    assert c.seq == 77 and c.t0 == 12.5 and c.desc_id == 3
    np.testing.assert_array_equal(c.data, x)


def test_decision_validation():
    base = dict(stream="s", label="left", p_left=0.7, p_right=0.3, reason="ok", votes_left=3,
                votes_right=1, seq=9, t_source=1.0, t_published=1.1)
    d = decode_json(Decision(**base).encode(), Decision)
    assert d.label == "left"
    for bad in ({"p_right": 0.5}, {"label": "up"}, {"p_left": None}, {"reason": "because"}, {"version": 2}):
        with pytest.raises(WireError):
            decode_json(json.dumps({**base, "version": 1, "type": "decision", **bad}).encode(), Decision)


def test_unknown_version_is_named():
    with pytest.raises(WireError, match="version") as ei:
        decode_json(b'{"version": 3, "type": "marker", "label": "x", "t": 0}', Marker)
    assert ei.value.kind == "version"


def test_stream_of_key():
    assert stream_of("intentd/s1/eeg", "intentd") == "s1"
    assert stream_of("intentd/robot/state", "intentd") is None
    assert stream_of("other/s1/eeg", "intentd") is None
    assert stream_of("a/b/s1/eeg", "a/b") == "s1"


DIRECTIVE = {"version": 1, "type": "directive", "id": "5c" * 16, "stream": "s", "side": "right",
             "probability": 0.83, "evidence": 2.5, "rise_s": 0.4, "mode": "cued", "seq": 99,
             "t_source": 10.0, "t_published": 10.01, "cue": "go", "t_cue": 9.2, "model_id": "m", "daemon": "d"}


def test_directive_round_trip():
    d = decode_json(json.dumps(DIRECTIVE).encode(), Directive)
    assert (d.side, d.cue, d.t_cue, d.mode) == ("right", "go", 9.2, "cued")
    assert decode_json(d.encode(), Directive) == d
    none = decode_json(json.dumps({**DIRECTIVE, "side": "none"}).encode(), Directive)
    assert none.side == "none"  # cued mode's explicit no-decision
    # A newer producer's extra field is ignored; the self-paced form has no cue.
    sp = {**DIRECTIVE, "mode": "self_paced", "cue": None, "t_cue": None, "extra": 1}
    assert decode_json(json.dumps(sp).encode(), Directive).cue is None
    assert directive_key("intentd", "s1") == "intentd/s1/directive"
    assert stream_of(directive_key("intentd", "s1"), "intentd") == "s1"


@pytest.mark.parametrize("bad", [
    {"id": "5C" * 16}, {"id": "5c" * 15}, {"id": None}, {"side": "up"}, {"probability": 1.5},
    {"evidence": float("nan")}, {"rise_s": -1.0}, {"seq": -1}, {"t_source": None},
    {"cue": None},  # a cue time without its cue
    {"cue": None, "t_cue": None},  # cued without a cue
    {"t_cue": None},  # cue without its time
    {"mode": "self_paced"},  # self-paced with a cue
    {"mode": "self_paced", "cue": None, "t_cue": None, "side": "none"},  # self-paced none
    {"mode": "sometimes"}, {"version": 2}, {"type": "decision"},
])
def test_directive_rejections(bad):
    with pytest.raises(WireError) as ei:
        decode_json(json.dumps({**DIRECTIVE, **bad}).encode(), Directive)
    assert ei.value.kind in {"value", "version", "type"}
