import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.wire import (
    Decision,
    EStop,
    Marker,
    StreamInfo,
    WireError,
    decode_chunk,
    decode_json,
    encode_chunk,
)
from daemon.wire.keys import stream_of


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
    for model in (StreamInfo, Marker, Decision, EStop):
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
