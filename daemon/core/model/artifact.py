"""The model artifact: a versioned ``.npz`` of plain arrays plus JSON metadata. Never pickle.

Layout (``np.savez``, loaded with ``allow_pickle=False``):

- ``__meta__``: uint8 array holding UTF-8 JSON: format name and version, channel names,
  engine configuration (DSP, features, classifier, decision defaults), classifier kind,
  provenance (dataset, subject, runs, date, scores, library versions), and a manifest of
  every array (shape, dtype, SHA-256).
- ``reference``: (n, n) SPD reference of the tangent space (Riemannian mean of training covs),
  or (n_branches, n, n), one per branch, for a filter bank (``EngineConfig.branches``; older
  files have one branch and load unchanged).
- ``clf.<name>``: classifier parameters (see ``daemon.core.classifier.PARAM_SCHEMA``).
- ``rest.<name>`` (models with a rest stage): the rest-vs-intention classifier's
  parameters; the metadata's ``rest`` record names its kind and structure (``two_stage``).
  A model without it is binary (left/right) and gets the study's decision policy.

``model_id`` is ``sha256:`` + the hash of the metadata (without the id) and all arrays, so a
file edited in any way (including a swapped channel order) fails verification.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from daemon.config.engine import EngineConfig
from daemon.core.classifier import PARAM_SCHEMA

FORMAT = "intentd-model"
FORMAT_VERSION = 1
MAX_FILE_BYTES = 512 * 1024 * 1024


class ArtifactError(ValueError):
    """A model file that cannot be used; the message names the fault."""


REST_STRUCTURES = ("two_stage",)


@dataclass(frozen=True)
class RestStage:
    """The rest-vs-intention stage of a model (see :mod:`daemon.core.classifier.staged`)."""

    classifier: str
    params: dict[str, np.ndarray]
    structure: str = "two_stage"


@dataclass(frozen=True)
class Model:
    channels: tuple[str, ...]
    engine: EngineConfig
    reference: np.ndarray
    classifier: str
    params: dict[str, np.ndarray]
    provenance: dict[str, Any] = field(default_factory=dict)
    model_id: str = ""
    rest: RestStage | None = None

    @property
    def n_channels(self) -> int:
        return len(self.channels)


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _content_id(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    for name in sorted(arrays):
        h.update(name.encode())
        h.update(_sha(arrays[name]).encode())
    return "sha256:" + h.hexdigest()


def _arrays_of(model: Model) -> dict[str, np.ndarray]:
    arrays = {"reference": np.asarray(model.reference, dtype=np.float64)}
    for k, v in model.params.items():
        arrays[f"clf.{k}"] = np.asarray(v)
    if model.rest is not None:
        for k, v in model.rest.params.items():
            arrays[f"rest.{k}"] = np.asarray(v)
    return arrays


def _meta_of(model: Model, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "channels": list(model.channels),
        "engine": _engine_record(model.engine),
        "classifier": model.classifier,
        "provenance": model.provenance,
        "arrays": {
            k: {"shape": list(a.shape), "dtype": a.dtype.str, "sha256": _sha(a)} for k, a in arrays.items()
        },
    }
    if model.rest is not None:  # absent for binary models: their metadata and ids are unchanged
        meta["rest"] = {"classifier": model.rest.classifier, "structure": model.rest.structure}
    return meta


def _engine_record(engine: EngineConfig) -> dict[str, Any]:
    rec = engine.model_dump(mode="json")
    if rec["dsp"].get("rest_band") is None:  # absent when unset: older models' metadata and ids are unchanged
        rec["dsp"].pop("rest_band", None)
    if rec["features"].get("rest_window") is None:  # likewise
        rec["features"].pop("rest_window", None)
    return rec


def with_id(model: Model) -> Model:
    """The same model with its content id filled in."""
    arrays = _arrays_of(model)
    mid = _content_id(_meta_of(model, arrays), arrays)
    return Model(model.channels, model.engine, model.reference, model.classifier, model.params, model.provenance, mid,
                 model.rest)


def save_model(model: Model, path: str | Path) -> str:
    """Write the artifact atomically (temp file + rename); return its model id."""
    validate_model(model)
    arrays = _arrays_of(model)
    meta = _meta_of(model, arrays)
    meta["model_id"] = _content_id(meta, arrays)
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(p)
    return meta["model_id"]


def load_model(path: str | Path) -> Model:
    """Load and verify an artifact; raise :class:`ArtifactError` naming the fault."""
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise ArtifactError(f"{p}: cannot read model file: {exc.strerror}") from None
    if size > MAX_FILE_BYTES:
        raise ArtifactError(f"{p}: {size} bytes exceeds the {MAX_FILE_BYTES}-byte limit")
    try:
        raw = p.read_bytes()  # bounded above; parsing from memory leaks no file handle on errors
    except OSError as exc:
        raise ArtifactError(f"{p}: cannot read model file: {exc.strerror or exc}") from None
    return _from_contents(_read_npz(raw, str(p)), str(p))


_ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header; an empty archive


def _read_npz(raw: bytes, where: str) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` held in memory. Every failure is an :class:`ArtifactError` in
    intentd's words: numpy's own texts for such files advise loading them with pickle, which a
    model file never needs and an operator must never be told to do."""
    if raw[:6] == b"\x93NUMPY":
        raise ArtifactError(f"{where}: a single .npy array, not a model file (an .npz archive)")
    if raw[:4] not in _ZIP_SIGNATURES:
        raise ArtifactError(f"{where}: not a model file: not an .npz archive (no zip signature)")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            # zipfile raises RuntimeError (not BadZipFile) for a member flagged encrypted.
            locked = [i.filename for i in npz.zip.infolist() if i.flag_bits & 0x1]
            if locked:
                raise ArtifactError(f"{where}: encrypted entries {locked} (a model file is a plain .npz)")
            contents = {k: _member(npz, k, where) for k in npz.files}
    except (zipfile.BadZipFile, EOFError, zlib.error, OSError) as exc:
        raise ArtifactError(f"{where}: damaged .npz archive (truncated or corrupt: {_zip_detail(exc)})") from None
    except NotImplementedError:
        raise ArtifactError(f"{where}: the archive uses a zip feature (version or compression) "
                            "that model files do not use") from None
    return contents


def _member(npz: Any, name: str, where: str) -> np.ndarray:
    """One member of the archive: a plain array, or an ArtifactError that says which and why."""
    try:
        a = npz[name]
    except ValueError:  # object data (numpy would suggest allow_pickle) or an unreadable header
        raise ArtifactError(f"{where}: member {name!r} is not a plain array "
                            "(object data or a corrupt array header)") from None
    except KeyError:
        raise ArtifactError(f"{where}: member {name!r} is listed but missing from the archive") from None
    if not isinstance(a, np.ndarray):  # np.load hands back the raw bytes of a non-.npy member
        raise ArtifactError(f"{where}: member {name!r} is not an array (.npy)")
    return a


def _zip_detail(exc: BaseException) -> str:
    """zipfile's short reason (it names the fault, never pickle); a generic one otherwise."""
    if isinstance(exc, zipfile.BadZipFile) and str(exc):
        return str(exc)
    return "unexpected end of data" if isinstance(exc, EOFError) else type(exc).__name__


def _from_contents(contents: dict[str, np.ndarray], where: str) -> Model:
    raw = contents.pop("__meta__", None)
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise ArtifactError(f"{where}: no __meta__ record")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{where}: metadata is not JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ArtifactError(f"{where}: not an {FORMAT} file")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ArtifactError(
            f"{where}: model format version {meta.get('format_version')!r} is not supported (expected {FORMAT_VERSION})"
        )
    manifest = meta.get("arrays")
    if not isinstance(manifest, dict) or set(manifest) != set(contents):
        raise ArtifactError(
            f"{where}: arrays {sorted(contents)} do not match the manifest {sorted(manifest or {})}"
        )
    for name, a in contents.items():
        entry = manifest[name]
        if list(a.shape) != entry.get("shape") or a.dtype.str != entry.get("dtype"):
            raise ArtifactError(f"{where}: array {name!r} has shape {a.shape} {a.dtype.str}, manifest says "
                                f"{entry.get('shape')} {entry.get('dtype')}")
        if _sha(a) != entry.get("sha256"):
            raise ArtifactError(f"{where}: array {name!r} fails its checksum (file tampered or corrupt)")
    claimed = meta.pop("model_id", None)
    if claimed != _content_id(meta, contents):
        raise ArtifactError(f"{where}: metadata fails its checksum (model_id mismatch: tampered or corrupt)")
    try:
        engine = EngineConfig.model_validate(meta["engine"])
    except (ValidationError, KeyError) as exc:
        raise ArtifactError(f"{where}: invalid engine configuration: {exc}") from None
    params = {k[4:]: v for k, v in contents.items() if k.startswith("clf.")}
    if "reference" not in contents:
        raise ArtifactError(f"{where}: no reference matrix")
    # The checksums only prove integrity, not intent: a forged file can be self-consistent.
    channels = meta.get("channels")
    if not isinstance(channels, list) or not all(isinstance(c, str) for c in channels):
        raise ArtifactError(f"{where}: channels must be a list of names")
    if not isinstance(meta.get("classifier"), str):
        raise ArtifactError(f"{where}: classifier kind must be a string")
    if not isinstance(meta.get("provenance", {}), dict):
        raise ArtifactError(f"{where}: provenance must be a mapping")
    rest = None
    rest_params = {k[5:]: v for k, v in contents.items() if k.startswith("rest.")}
    if "rest" in meta or rest_params:
        r = meta.get("rest")
        if not isinstance(r, dict) or not isinstance(r.get("classifier"), str) \
                or r.get("structure") not in REST_STRUCTURES:
            raise ArtifactError(f"{where}: rest stage record must name a classifier and a structure "
                                f"in {REST_STRUCTURES}, got {r!r}")
        rest = RestStage(r["classifier"], rest_params, r["structure"])
    model = Model(
        channels=tuple(channels),
        engine=engine,
        reference=contents["reference"],
        classifier=meta["classifier"],
        params=params,
        provenance=meta.get("provenance") or {},
        model_id=claimed,
        rest=rest,
    )
    try:
        validate_model(model)
    except ArtifactError as exc:
        raise ArtifactError(f"{where}: {exc}") from None
    return model


def validate_model(model: Model) -> None:
    """Semantic checks: shapes agree with the channel count, reference SPD, known classifier."""
    n = len(model.channels)
    if n < 1 or len(set(model.channels)) != n or not all(isinstance(c, str) and c for c in model.channels):
        raise ArtifactError("channel names must be non-empty, unique strings")
    ref = np.asarray(model.reference)
    n_branches = len(model.engine.branches)
    expected = (n, n) if n_branches == 1 else (n_branches, n, n)
    if ref.shape != expected:
        raise ArtifactError(f"reference is {ref.shape}, expected {expected} for {n} channels and "
                            f"{n_branches} filter-bank branches")
    if not np.all(np.isfinite(ref)) or not np.allclose(ref, np.swapaxes(ref, -1, -2), rtol=1e-10, atol=0):
        raise ArtifactError("reference is not a finite symmetric matrix")
    if np.min(np.linalg.eigvalsh(ref)[..., 0]) <= 0:
        raise ArtifactError("reference is not positive definite")
    own, rest_branches = model.engine.stage_branches
    if model.rest is None and model.engine.rest_has_own_branch:
        raise ArtifactError("dsp.rest_band or features.rest_window is set but the model has no rest stage")
    _validate_classifier(model.classifier, model.params, n, len(own), "")
    if model.rest is not None:
        _validate_classifier(model.rest.classifier, model.rest.params, n, len(rest_branches), "rest stage: ")
        if model.classifier == "mdm" or model.rest.classifier == "mdm":
            raise ArtifactError("a rest stage needs vector (tangent-space) classifiers, not MDM")


def _validate_classifier(kind: str, p: dict[str, np.ndarray], n: int, n_branches: int, what: str) -> None:
    try:
        _check_params(kind, p, n, n_branches)
    except ArtifactError as exc:
        raise ArtifactError(f"{what}{exc}") from None


def _check_params(kind: str, p: dict[str, np.ndarray], n: int, n_branches: int) -> None:
    if kind not in PARAM_SCHEMA:
        raise ArtifactError(f"unknown classifier kind {kind!r}")
    schema = PARAM_SCHEMA[kind]
    if set(p) != set(schema):
        raise ArtifactError(f"classifier {kind!r} needs parameters {sorted(schema)}, got {sorted(p)}")
    for k, ndim in schema.items():
        a = np.asarray(p[k])
        if a.ndim != ndim:
            raise ArtifactError(f"parameter {k!r} has {a.ndim} dimensions, expected {ndim}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ArtifactError(f"parameter {k!r} has non-finite values")
    d = n_branches * n * (n + 1) // 2  # tangent vectors of the branches it reads, concatenated
    if kind == "svm" and (p["support_vectors"].shape[1] != d or p["dual_coef"].shape[0] != p["support_vectors"].shape[0]):
        raise ArtifactError(f"SVM support vectors {p['support_vectors'].shape} / coefficients {p['dual_coef'].shape} "
                            f"do not fit {d} features")
    if kind == "logreg" and p["coef"].shape[0] != d:
        raise ArtifactError(f"logistic coefficients {p['coef'].shape} do not fit {d} features")
    if kind == "mlp" and (p["w0"].shape[0] != d or p["w0"].shape[1] != p["b0"].shape[0] != p["w1"].shape[0]):
        raise ArtifactError("MLP weight shapes are inconsistent")
    if kind == "mdm" and p["means"].shape != (2, n, n):
        raise ArtifactError(f"MDM means {p['means'].shape}, expected (2, {n}, {n})")
    if kind == "forest":
        nodes = p["left"].shape[0]
        if not all(p[k].shape[0] == nodes for k in ("right", "feature", "threshold", "p_right")):
            raise ArtifactError("forest node arrays differ in length")
        for k in ("left", "right"):
            inner = p[k] >= 0
            # Children after their parent (as scikit-learn builds trees): no cycles, bounded walk.
            if p[k].max() >= nodes or p[k].min() < -1 or np.any(p[k][inner] <= np.flatnonzero(inner)):
                raise ArtifactError(f"forest {k} child index out of range")
        if p["roots"].min() < 0 or p["roots"].max() >= nodes or p["feature"].min() < 0 or p["feature"].max() >= d:
            raise ArtifactError("forest root or feature index out of range")
