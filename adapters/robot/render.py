"""Offscreen recording of a run: cheap state snapshots while running, frames rendered at save.

Rendering in software (OSMesa) costs ~0.1-0.2 s per frame, far too slow to do inside a real-time
control loop, so :class:`FrameRecorder` only copies ``qpos`` at ``fps`` frames per simulated
second and renders them all in :meth:`save`. The GL backend is chosen by ``MUJOCO_GL`` (``egl``
or ``osmesa``), which must be set before ``mujoco`` is first imported; ``intentd robot`` sets
``osmesa`` when it is unset and there is no display.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np

from adapters.robot.scene import NAMES
from daemon.config.robot import RobotConfig


class FrameRecorder:
    """Collect snapshots of a simulation and write them as GIF, MP4 or a folder of PNGs."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 480,
        height: int = 360,
        fps: float = 20.0,
        camera: str = NAMES["camera"],
        max_frames: int = 5000,
        antialias: int | None = None,
        shadows: bool = True,
    ) -> None:
        self.model = model
        self.width, self.height, self.fps = width, height, fps
        self.antialias = antialias  # multisamples; None keeps the model's <quality offsamples>
        self.shadows = shadows  # shadow maps are most of a software-rendered frame's cost
        self.camera = camera if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) >= 0 else -1
        self.max_frames = max_frames
        self.snapshots: list[np.ndarray] = []
        self._next_t = 0.0

    @classmethod
    def from_config(cls, model: mujoco.MjModel, rc: RobotConfig) -> FrameRecorder:
        """A recorder with the ``robot.record_*`` settings."""
        return cls(model, rc.record_width, rc.record_height, rc.record_fps, antialias=rc.record_antialias,
                   shadows=rc.record_shadows)

    def capture(self, data: mujoco.MjData) -> bool:
        """Store a snapshot if a frame is due at ``data.time``; True if one was stored."""
        if data.time + 1e-9 < self._next_t or len(self.snapshots) >= self.max_frames:
            return False
        self.snapshots.append(data.qpos.copy())
        self._next_t = data.time + 1.0 / self.fps
        return True

    def render(self) -> list[np.ndarray]:
        """Render every snapshot (H x W x 3 uint8). Raises if no GL context can be created."""
        data = mujoco.MjData(self.model)
        saved = self.model.vis.quality.offsamples
        if self.antialias is not None:  # read when the renderer's GL context is made
            self.model.vis.quality.offsamples = self.antialias
        try:
            renderer = mujoco.Renderer(self.model, self.height, self.width)
        finally:
            self.model.vis.quality.offsamples = saved
        try:
            frames = []
            for qpos in self.snapshots:
                data.qpos[:] = qpos
                mujoco.mj_forward(self.model, data)
                renderer.update_scene(data, camera=self.camera)
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
                frames.append(renderer.render().copy())
            return frames
        finally:
            renderer.close()

    def save(self, path: str | Path) -> Path:
        """Write ``.gif``, ``.mp4`` (needs the imageio-ffmpeg package) or, otherwise, PNGs in a folder."""
        p = Path(path)
        frames = self.render()
        if not frames:
            raise ValueError("no frames were captured")
        suffix = p.suffix.lower()
        if suffix == ".gif":
            write_gif(p, frames, self.fps)
        elif suffix in (".mp4", ".mkv", ".webm"):
            iio.imwrite(p, np.stack(frames), fps=self.fps, codec="libx264" if suffix == ".mp4" else None)
        else:
            p.mkdir(parents=True, exist_ok=True)
            for k, frame in enumerate(frames):
                iio.imwrite(p / f"frame_{k:05d}.png", frame)
        return p


def write_gif(path: Path, frames: list[np.ndarray], fps: float, palette_frames: int = 8) -> None:
    """An endless GIF with one 256-colour palette for all frames.

    The palette is a median cut of ``palette_frames`` evenly spaced frames, and every frame is
    mapped to it without dithering: a fixed camera over a scene whose colours do not change
    needs no palette per frame, and this writes about 10x faster than quantizing each frame.
    """
    from PIL import Image

    step = max(1, len(frames) // palette_frames)
    sample = Image.fromarray(np.concatenate(frames[::step][:palette_frames], axis=0))
    palette = sample.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    # GIF frame durations are in milliseconds; loop=0 repeats forever.
    images[0].save(path, save_all=True, append_images=images[1:], duration=1000.0 / fps, loop=0)
