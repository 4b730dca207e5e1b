import json
import zipfile

import numpy as np
import pytest

from daemon.config import parse_config
from daemon.core.model import ArtifactError, Model, load_model, save_model, with_id
from daemon.core.model.artifact import _sha


def small_model(kind="logreg", n=4) -> Model:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n))
    d = n * (n + 1) // 2
    params = {
        "logreg": {"coef": rng.standard_normal(d), "intercept": np.array([0.1])},
        "svm": {
            "support_vectors": rng.standard_normal((5, d)), "dual_coef": rng.standard_normal(5),
            "intercept": np.array([0.2]), "gamma": np.array([0.01]), "platt": np.array([-1.5, 0.1]),
        },
    }[kind]
    engine = parse_config({"engine": {"classifier": {"kind": kind}}}, {}).engine
    return with_id(Model(tuple(f"C{i}" for i in range(n)), engine, a @ a.T + n * np.eye(n), kind, params,
                         {"dataset": "test", "subject": 1}))


@pytest.mark.parametrize("kind", ["logreg", "svm"])
def test_round_trip_is_exact(tmp_path, kind):
    m = small_model(kind)
    mid = save_model(m, tmp_path / "m.npz")
    assert mid == m.model_id and mid.startswith("sha256:")
    back = load_model(tmp_path / "m.npz")
    assert back.channels == m.channels and back.engine == m.engine and back.classifier == kind
    np.testing.assert_array_equal(back.reference, m.reference)
    for k in m.params:
        np.testing.assert_array_equal(back.params[k], m.params[k])
    assert back.model_id == mid and back.provenance == m.provenance


def rewrite(src, dst, edit_meta=None, edit_arrays=None, keep_hashes=False):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays.pop("__meta__").tobytes())
    if edit_arrays:
        edit_arrays(arrays)
        if keep_hashes:  # a forger who recomputes the manifest hashes
            for k, a in arrays.items():
                meta["arrays"][k] = {"shape": list(a.shape), "dtype": a.dtype.str, "sha256": _sha(a)}
    if edit_meta:
        edit_meta(meta)
    np.savez(dst, __meta__=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)


def test_corrupt_variants_are_refused_with_the_fault_named(tmp_path):
    good = tmp_path / "good.npz"
    save_model(small_model("svm"), good)
    raw = good.read_bytes()

    def refused(path, *words):
        with pytest.raises(ArtifactError) as ei:
            load_model(path)
        msg = str(ei.value).lower()
        assert all(w in msg for w in words), msg

    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    refused(tmp_path / "trunc.npz", "truncated")
    refused(tmp_path / "missing.npz", "cannot read")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    refused(tmp_path / "junk.npz", "not an .npz")

    cases = {
        "version": dict(edit_meta=lambda m: m.update(format_version=99)),
        "not an": dict(edit_meta=lambda m: m.update(format="something-else")),
        "checksum": dict(edit_meta=lambda m: m.update(channels=list(reversed(m["channels"])))),  # swapped order
        "tampered": dict(edit_arrays=lambda a: a["reference"].__setitem__((0, 0), 99.0)),
    }
    for word, kw in cases.items():
        p = tmp_path / f"{word.replace(' ', '_')}.npz"
        rewrite(good, p, **kw)
        refused(p, word)
    # Forged hashes but inconsistent shapes: semantic validation names the field.
    p = tmp_path / "shape.npz"
    rewrite(good, p, edit_arrays=lambda a: a.update({"clf.support_vectors": a["clf.support_vectors"][:, :7]}),
            keep_hashes=True, edit_meta=lambda m: m.pop("model_id"))
    refused(p, "checksum")


def test_semantic_validation_catches_forged_but_consistent_files(tmp_path):
    from daemon.core.model.artifact import _arrays_of, _content_id, _meta_of

    m = small_model("svm")
    bad = Model(m.channels, m.engine, m.reference, "svm",
                {**m.params, "support_vectors": m.params["support_vectors"][:, :7]}, {})
    arrays = _arrays_of(bad)
    meta = _meta_of(bad, arrays)
    meta["model_id"] = _content_id(meta, arrays)
    np.savez(tmp_path / "f.npz", __meta__=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    with pytest.raises(ArtifactError, match="support vectors"):
        load_model(tmp_path / "f.npz")
    with pytest.raises(ArtifactError, match="positive definite"):
        save_model(Model(m.channels, m.engine, -m.reference, "logreg", small_model().params), tmp_path / "g.npz")


def test_no_pickle_in_file(tmp_path):
    save_model(small_model(), tmp_path / "m.npz")
    with zipfile.ZipFile(tmp_path / "m.npz") as z:
        for name in z.namelist():
            header = z.read(name)[:128]
            assert b"'descr': '|O'" not in header and b"pickle" not in header


def test_refusals_are_in_our_words_never_numpy_pickle_advice(tmp_path):
    """What an operator reads for each kind of broken file (status last_rejection and the log
    carry this text): the fault, and never numpy's advice to load the file with pickle."""
    good = tmp_path / "good.npz"
    save_model(small_model("svm"), good)
    raw = good.read_bytes()
    with np.load(good, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    files = {
        "random": np.random.default_rng(4).bytes(4096),
        "truncated": raw[: len(raw) // 2],
        "npy": b"\x93NUMPY" + raw[6:64],
    }
    np.savez(tmp_path / "missing.npz", **{k: v for k, v in arrays.items() if k != "clf.platt"})
    np.savez(tmp_path / "objects.npz", **arrays, extra=np.array([{"a": 1}], dtype=object))
    with zipfile.ZipFile(tmp_path / "member.npz", "w") as zf:
        for k, v in arrays.items():
            np.lib.format.write_array(zf.open(f"{k}.npy", "w"), v)
        zf.writestr("notes.txt", b"hello")
    for name, data in files.items():
        (tmp_path / f"{name}.npz").write_bytes(data)
    rewrite(good, tmp_path / "hash.npz", edit_arrays=lambda a: a["clf.dual_coef"].__setitem__(0, 5.0))
    expected = {
        "random": "not a model file: not an .npz archive (no zip signature)",
        "truncated": "damaged .npz archive (truncated or corrupt:",
        "npy": "a single .npy array, not a model file",
        "missing": "do not match the manifest",
        "objects": "member 'extra' is not a plain array (object data or a corrupt array header)",
        "member": "member 'notes.txt' is not an array (.npy)",
        "hash": "array 'clf.dual_coef' fails its checksum (file tampered or corrupt)",
    }
    for name, text in expected.items():
        with pytest.raises(ArtifactError) as ei:
            load_model(tmp_path / f"{name}.npz")
        msg = str(ei.value)
        assert msg.startswith(f"{tmp_path / name}.npz: ") and text in msg, (name, msg)
        assert "pickle" not in msg.lower(), (name, msg)
