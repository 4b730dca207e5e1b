"""Which model serves which stream: ``<model_dir>/<stream>.npz``, then ``<subject>.npz``, then
the default. Loaded files are cached by (path, size, mtime); a file that fails to load is
refused with its reason and never replaces a working model."""

from __future__ import annotations

import logging
from pathlib import Path

from daemon.config.service import ServiceConfig
from daemon.core.model import ArtifactError, Model, load_model

log = logging.getLogger("intentd.models")


class ModelRegistry:
    def __init__(self, cfg: ServiceConfig, base: Path | None = None) -> None:
        self.cfg = cfg
        self.base = base or Path.cwd()
        self._cache: dict[Path, tuple[tuple[int, int], Model]] = {}
        self.errors: dict[str, str] = {}

    def _path(self, p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else self.base / q

    def candidates(self, stream: str, subject: str = "") -> list[Path]:
        d = self._path(self.cfg.model_dir)
        out = [d / f"{stream}.npz"]
        if subject:
            out.append(d / f"{subject}.npz")
        if self.cfg.default_model:
            out.append(self._path(self.cfg.default_model))
        return out

    def resolve(self, stream: str, subject: str = "") -> tuple[Model | None, str | None]:
        """(model, None) or (None, reason). The first existing candidate decides."""
        for path in self.candidates(stream, subject):
            if path.is_file():
                try:
                    return self.load(path), None
                except ArtifactError as exc:
                    return None, str(exc)
        return None, f"no model: none of {', '.join(str(p) for p in self.candidates(stream, subject))} exists"

    def load(self, path: Path) -> Model:
        st = path.stat()
        key = (st.st_size, st.st_mtime_ns)
        hit = self._cache.get(path)
        if hit and hit[0] == key:
            return hit[1]
        try:
            model = load_model(path)
        except ArtifactError as exc:
            self.errors[str(path)] = str(exc)
            log.error("model refused: %s", exc)
            raise
        except Exception as exc:  # noqa: BLE001 - a loader bug must refuse the file, not kill the daemon
            # Found by fuzz/run.py (model_file): load_model can raise e.g. TypeError on a forged file.
            msg = f"{path}: unreadable model file ({type(exc).__name__}: {exc})"
            self.errors[str(path)] = msg
            log.error("model refused: %s", msg)
            raise ArtifactError(msg) from None
        self.errors.pop(str(path), None)
        self._cache[path] = (key, model)
        log.info("model loaded: %s (%s, %d channels, %s)", path, model.model_id[:19], model.n_channels,
                 model.classifier)
        return model
