"""Offscreen rendering through ``mujoco.Renderer`` and MP4 writing.

``MUJOCO_GL`` defaults to ``egl`` (set by the ``mjrescue`` package,
``mjrescue_pkg/__init__.py``, before MuJoCo is imported). With Mesa's EGL it renders
on the CPU (llvmpipe); on a GPU machine the same code uses the GPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from mjrescue.models.atomic import atomic_path

GL_HELP = (
    "MuJoCo could not create an offscreen OpenGL context (MUJOCO_GL={gl!r}): {err}. "
    "Choose a backend with MUJOCO_GL=egl (headless; needs the system packages "
    "libegl1 and libgl1-mesa-dri, or an NVIDIA driver), MUJOCO_GL=osmesa (software; "
    "needs libosmesa6) or MUJOCO_GL=glfw (needs a display and libglfw3), set before "
    "Python imports mujoco (import mjrescue before mujoco, or export the variable)."
)


@dataclass
class Overlays:
    """Extra primitives drawn over the scene: line segments and dots (world coords).

    Segments are drawn as MuJoCo ``mjGEOM_LINE`` geoms ``line_px`` pixels wide and dots
    as flat squares (``mjGEOM_BOX`` of half-size ``size`` and no height), not as
    capsules and spheres: every capsule or sphere is a tessellated mesh, and a frame
    with a few hundred of them (a trail, the sensor rings) rendered about 5x slower on
    Mesa's software EGL than the scene alone, where lines and flat squares cost about
    as much as the scene (``mjrescue bench``, section ``render``). ``width`` is kept
    for callers that size other things by it.
    """

    segments: list[tuple[np.ndarray, np.ndarray, tuple[float, float, float, float]]] = field(
        default_factory=list
    )
    points: list[tuple[np.ndarray, tuple[float, float, float, float], float]] = field(
        default_factory=list
    )
    width: float = 0.01
    line_px: float = 2.0

    def segment(self, p0, p1, rgba=(1, 1, 0, 0.8)) -> None:
        self.segments.append((np.asarray(p0, float), np.asarray(p1, float), rgba))

    def point(self, p, rgba=(1, 1, 1, 0.8), size=0.02) -> None:
        self.points.append((np.asarray(p, float), rgba, size))


class SceneRenderer:
    """A ``mujoco.Renderer`` with named cameras and overlays.

    ``render(data, camera="top")`` returns an ``(height, width, 3)`` uint8 frame.
    """

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480):
        self.model = model
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as err:  # noqa: BLE001 - re-raised with the fix
            raise RuntimeError(GL_HELP.format(gl=os.environ.get("MUJOCO_GL"), err=err)) from err
        self._opt = mujoco.MjvOption()
        for g in range(6):
            self._opt.geomgroup[g] = 1
            self._opt.sitegroup[g] = 1 if g < 4 else 0

    def render(self, data: mujoco.MjData, camera: str | int = "top",
               overlays: Overlays | None = None) -> np.ndarray:
        self._renderer.update_scene(data, camera=camera, scene_option=self._opt)
        if overlays is not None:
            self._draw(overlays)
        return self._renderer.render().copy()

    def _draw(self, ov: Overlays) -> None:
        scn = self._renderer.scene
        eye, zero = np.eye(3).reshape(-1), np.zeros(3)
        for p0, p1, rgba in ov.segments:
            if scn.ngeom >= scn.maxgeom:
                break
            g = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, zero, zero, eye,
                                np.asarray(rgba, np.float32))
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, ov.line_px, p0, p1)
            scn.ngeom += 1
        for p, rgba, size in ov.points:
            if scn.ngeom >= scn.maxgeom:
                break
            g = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX, np.array([size, size, 0.0]), p,
                                eye, np.asarray(rgba, np.float32))
            g.specular = 0.0
            scn.ngeom += 1

    def close(self) -> None:
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


#: The video defaults of every command and report that writes an episode as MP4.
VIDEO_FPS = 10
VIDEO_SIZE = (640, 480)


def fit_frame(frame: np.ndarray, size: tuple[int, int] = VIDEO_SIZE) -> np.ndarray:
    """``frame`` scaled to fit ``size`` = (width, height), aspect kept, centred on black
    (Pillow's Lanczos resampling); a frame of that size comes back as it is."""
    frame = np.asarray(frame, dtype=np.uint8)
    w, h = int(size[0]), int(size[1])
    if frame.shape[1] == w and frame.shape[0] == h:
        return frame
    from PIL import Image

    s = min(w / frame.shape[1], h / frame.shape[0])
    nw, nh = max(1, round(frame.shape[1] * s)), max(1, round(frame.shape[0] * s))
    img = Image.fromarray(frame).resize((nw, nh), Image.Resampling.LANCZOS)
    out = np.zeros((h, w, 3), np.uint8)
    y0, x0 = (h - nh) // 2, (w - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = np.asarray(img)[..., :3]
    return out


def draw_hud(frame: np.ndarray, lines: list[str]) -> np.ndarray:
    """``lines`` of text in the frame's top-left corner, white on a dark band (Pillow's
    default bitmap font; drawn on the CPU after MuJoCo's render, a fraction of a
    millisecond a frame)."""
    if not lines:
        return frame
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    d = ImageDraw.Draw(img)
    x0, y0, pad, step = 6, 6, 3, 12
    width = max(int(d.textlength(s)) for s in lines)
    d.rectangle([x0 - pad, y0 - pad, x0 + width + pad, y0 + step * len(lines) + pad - 2],
                fill=(20, 20, 20))
    for k, s in enumerate(lines):
        d.text((x0, y0 + step * k), s, fill=(255, 255, 255))
    return np.asarray(img)


def write_mp4(frames, path: str | Path, fps: float) -> Path:
    """Write RGB uint8 frames to an H.264 MP4 through imageio-ffmpeg, atomically.

    The video is encoded into a temporary file next to ``path`` and renamed over
    it when complete (:mod:`mjrescue.models.atomic`): an interrupted write leaves
    no partial video and the previous one intact.
    """
    import imageio.v2 as imageio

    path = Path(path)
    frames = list(frames)
    if not frames:
        raise ValueError("write_mp4: no frames")
    with atomic_path(path) as tmp:
        w = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                               macro_block_size=8, ffmpeg_log_level="error")
        try:
            for f in frames:
                w.append_data(np.asarray(f, dtype=np.uint8))
        finally:
            # imageio's ``with`` leaves the writer open when the body raises, and ffmpeg
            # would then create the temporary file again after it was removed: close it
            # (ffmpeg exits) before atomic_path cleans up
            w.close()
    return path


def write_png(frame: np.ndarray, path: str | Path) -> Path:
    """Write one RGB uint8 frame as PNG, atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    with atomic_path(path) as tmp:
        imageio.imwrite(tmp, np.asarray(frame, dtype=np.uint8), format="PNG")
    return path
