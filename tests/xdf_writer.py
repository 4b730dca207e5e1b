"""A minimal writer of the XDF container (file header, stream headers, one samples chunk per
stream, float32 or string), for streams the XDF project's example files do not have (an
irregular-rate EEG stream with channel metadata). Layout from the XDF specification: "XDF:",
then chunks [length-bytes count][length][tag][content]."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np


def _chunk(tag: int, content: bytes) -> bytes:
    return struct.pack("<BI", 4, len(content) + 2) + struct.pack("<H", tag) + content


def write_xdf(path: Path, streams: list[dict]) -> Path:
    """Each stream: name, type, srate, fmt ("float32" or "string"), t (n,), x (n, c) or strings,
    and optionally channels [(label, unit)]."""
    out = [b"XDF:", _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')]
    for sid, s in enumerate(streams, 1):
        n_ch = 1 if s["fmt"] == "string" else np.asarray(s["x"]).shape[1]
        chans = "".join(f"<channel><label>{lab}</label><unit>{unit}</unit><type>EEG</type></channel>"
                        for lab, unit in s.get("channels", []))
        xml = (f'<?xml version="1.0"?><info><name>{s["name"]}</name><type>{s["type"]}</type>'
               f'<channel_count>{n_ch}</channel_count><nominal_srate>{s["srate"]}</nominal_srate>'
               f'<channel_format>{s["fmt"]}</channel_format><desc><channels>{chans}</channels></desc></info>')
        out.append(_chunk(2, struct.pack("<I", sid) + xml.encode()))
    for sid, s in enumerate(streams, 1):
        body = []
        for t, v in zip(s["t"], s["x"], strict=True):
            body.append(struct.pack("<Bd", 8, t))
            if s["fmt"] == "string":
                body.append(struct.pack("<BI", 4, len(v.encode())) + v.encode())
            else:
                body.append(np.asarray(v, "<f4").tobytes())
        out.append(_chunk(3, struct.pack("<I", sid) + struct.pack("<BI", 4, len(s["t"])) + b"".join(body)))
    path.write_bytes(b"".join(out))
    return path
