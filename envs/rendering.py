"""Offscreen rendering through ``mujoco.Renderer`` and MP4 writing.

``MUJOCO_GL`` defaults to ``egl`` (set by the ``mjrescue`` package,
``mjrescue_pkg/__init__.py``, before MuJoCo is imported). With Mesa's EGL it renders
on the CPU (llvmpipe); on a GPU machine the same code uses the GPU.
"""

from __future__ import annotations

import contextlib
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

    Segments are ``line_px`` pixels wide; dots are squares of half-size ``size``
    metres. Both are projected through the frame's camera and drawn onto the
    rendered frame, alpha-blended (:meth:`SceneRenderer.render`), so they lie on top
    of the scene, like a HUD, rather than inside it. ``width`` is kept for callers that
    size other things by it.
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
        frame = self._renderer.render()
        if overlays is not None and (overlays.segments or overlays.points):
            return draw_overlays(frame, overlays, self.camera())
        return frame.copy()

    def camera(self) -> mujoco.MjvGLCamera:
        """The OpenGL camera of the last :meth:`render`: the mean of the scene's two
        eyes, as ``mjr_render`` uses it for a mono frame."""
        scn = self._renderer.scene
        return mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1])

    def close(self) -> None:
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


HUMAN_HELP = (
    "render_mode='human' opens a window through MuJoCo's viewer (GLFW), which found no "
    "display ({why}). Run on a desktop, or under a virtual one (`xvfb-run -a python ...`, "
    "Debian's xvfb package), or render frames with render_mode='rgb_array' "
    "(mjrescue.envs.rendering.notebook_video shows them in a notebook)."
)


class HumanViewer:
    """``render_mode="human"``: the scene in a window, MuJoCo's passive viewer
    (``mujoco.viewer.launch_passive``), updated once per env step.

    The window shows the env's ``MjData`` through the frames' camera (``top`` unless
    the config names another), the same geom and site groups as the offscreen frames,
    and the env's overlays (trails, sensor rings, routes) as scene geoms of the
    viewer's ``user_scn``: dots as spheres, segments as lines (``mjv_connector``).
    :meth:`show` waits until ``1 / fps`` s have passed since the last one, so an
    episode plays at the speed of its videos (Gymnasium's MuJoCo envs also pace their
    ``human`` frames to ``metadata["render_fps"]``). A window the user closed is left
    closed and the episode goes on. The display is checked first
    (:func:`display_problem`): MuJoCo's viewer ends the whole process when GLFW finds
    none, so this raises a ``RuntimeError`` (:data:`HUMAN_HELP`) instead.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, camera: str = "top",
                 fps: float = 10.0):
        why = display_problem()
        if why is not None:
            raise RuntimeError(HUMAN_HELP.format(why=why))
        import atexit
        import threading

        import mujoco.viewer

        before = set(threading.enumerate())
        self.viewer = mujoco.viewer.launch_passive(model, data, show_left_ui=False,
                                                   show_right_ui=False)
        self._threads = [th for th in threading.enumerate() if th not in before]
        atexit.register(self.close)
        self.period = 1.0 / float(fps)
        self._last = None
        with self.viewer.lock():
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id >= 0:
                self.viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
                self.viewer.cam.fixedcamid = cam_id
            for g in range(6):  # as SceneRenderer's frames
                self.viewer.opt.geomgroup[g] = 1
                self.viewer.opt.sitegroup[g] = 1 if g < 4 else 0

    def is_running(self) -> bool:
        return self.viewer is not None and self.viewer.is_running()

    def show(self, overlays: Overlays | None = None) -> None:
        """Draw the current state (and ``overlays``) in the window, paced to ``fps``."""
        import time

        if not self.is_running():
            return
        with self.viewer.lock():
            scn = self.viewer.user_scn
            scn.ngeom = 0
            if overlays is not None:
                _overlay_geoms(scn, overlays)
        self.viewer.sync()
        now = time.perf_counter()
        if self._last is not None and now - self._last < self.period:
            time.sleep(self.period - (now - self._last))
        self._last = time.perf_counter()

    def close(self) -> None:
        """Close the window and wait for the viewer's thread to end: one still tearing
        its window down when the interpreter exits crashes it (MuJoCo's GLFW adapter
        after ``glfw.terminate``, google-deepmind/mujoco#790), so this also runs at
        exit for a window never closed."""
        v, self.viewer = getattr(self, "viewer", None), None
        if v is not None:
            v.close()
            for th in getattr(self, "_threads", ()):
                th.join(timeout=10.0)


def display_problem() -> str | None:
    """Why no window can open here, or None: ``DISPLAY`` (or ``WAYLAND_DISPLAY``) unset,
    or an X display that Xlib's ``XOpenDisplay`` cannot open.

    Asked of libX11 through ctypes, not of GLFW: initialising GLFW in this process
    before MuJoCo's viewer does leaves the two at odds (the interpreter then crashes or
    hangs at exit, seen with mujoco 4.2 under Xvfb)."""
    import ctypes
    import ctypes.util

    display = os.environ.get("DISPLAY")
    if not display:
        return None if os.environ.get("WAYLAND_DISPLAY") else \
            "neither DISPLAY nor WAYLAND_DISPLAY is set"
    lib = ctypes.util.find_library("X11")
    if lib is None:
        return None  # no Xlib to ask: GLFW finds out
    x11 = ctypes.CDLL(lib)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        return f"DISPLAY={display!r} does not open"
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    x11.XCloseDisplay(handle)
    return None


def _overlay_geoms(scn: mujoco.MjvScene, ov: Overlays) -> None:
    """``ov``'s dots and segments as geoms of ``scn`` (a viewer's ``user_scn``), as many as
    it holds (``maxgeom``)."""
    eye = np.eye(3).reshape(-1)
    for p, rgba, size in ov.points:
        if scn.ngeom >= scn.maxgeom:
            return
        mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                            np.array([size, 0.0, 0.0]), np.asarray(p, np.float64), eye,
                            np.asarray(rgba, np.float32))
        scn.ngeom += 1
    for p0, p1, rgba in ov.segments:
        if scn.ngeom >= scn.maxgeom:
            return
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), eye,
                            np.asarray(rgba, np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, ov.line_px,
                             np.asarray(p0, np.float64), np.asarray(p1, np.float64))
        scn.ngeom += 1


def project(cam: mujoco.MjvGLCamera, points, width: int, height: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """World ``points`` (N, 3) to pixel coordinates (N, 2; x right, y down, as in the
    frames :meth:`SceneRenderer.render` returns) and their depth along the view axis.

    The same transform ``mjr_render`` sets up from an ``mjvGLCamera``: a look-at
    view (``pos``, ``forward``, ``up``) and ``glOrtho`` / ``glFrustum`` over
    ``frustum_center`` +- half the width, ``frustum_bottom`` .. ``frustum_top`` at
    ``frustum_near``, the half width following the frame's aspect unless
    ``frustum_width`` fixes it (MuJoCo's ``render_gl3.c``). Written here because
    MuJoCo exposes no projection helper; ``tests/platform/test_platform.py`` holds it to
    MuJoCo's own rendering of a marker."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    fwd = np.asarray(cam.forward, np.float64)
    up = np.asarray(cam.up, np.float64)
    right = np.array([fwd[1] * up[2] - fwd[2] * up[1], fwd[2] * up[0] - fwd[0] * up[2],
                      fwd[0] * up[1] - fwd[1] * up[0]])
    right /= np.linalg.norm(right)
    up = np.array([right[1] * fwd[2] - right[2] * fwd[1], right[2] * fwd[0] - right[0] * fwd[2],
                   right[0] * fwd[1] - right[1] * fwd[0]])
    d = pts - np.asarray(cam.pos, np.float64)
    x, y, depth = d @ right, d @ up, d @ fwd
    top, bottom = float(cam.frustum_top), float(cam.frustum_bottom)
    half_w = float(cam.frustum_width) or 0.5 * width / height * (top - bottom)
    if not cam.orthographic:
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = x * cam.frustum_near / depth, y * cam.frustum_near / depth
    xn = (x - cam.frustum_center) / half_w
    yn = (y - 0.5 * (top + bottom)) / (0.5 * (top - bottom))
    return np.stack([(xn + 1.0) * 0.5 * width, (1.0 - yn) * 0.5 * height], axis=1), depth


def _rgba255(rgba: list) -> list[tuple[int, int, int, int]]:
    c = np.clip(np.asarray(rgba, np.float64).reshape(-1, 4), 0.0, 1.0)
    return [tuple(v) for v in (255.0 * c + 0.5).astype(np.int64).tolist()]


def draw_overlays(frame: np.ndarray, ov: Overlays, cam: mujoco.MjvGLCamera) -> np.ndarray:
    """``frame`` with ``ov``'s segments and dots drawn on it (Pillow, alpha-blended).

    Drawn on the CPU after MuJoCo's render, not as scene geoms: on Mesa's software
    EGL every extra scene geom is another draw call. A 640x480 formation frame after
    60 steps (113 segments, 96 trail dots) cost 45-46 ms of CPU as scene geoms against
    37-38 ms without overlays, and 40 ms drawn here (``LP_NUM_THREADS=1``, 80 frames,
    2 shared cores; ``render_cpu_ms_*`` of ``mjrescue bench``, section ``render``).
    Runs of joined segments of one colour go to Pillow as one polyline. Parts behind a
    perspective camera's near plane are clipped away."""
    from PIL import Image, ImageDraw

    h, w = frame.shape[:2]
    ortho = bool(cam.orthographic)
    near = -np.inf if ortho else float(cam.frustum_near)
    fwd, pos = np.asarray(cam.forward, np.float64), np.asarray(cam.pos, np.float64)
    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    d = ImageDraw.Draw(img, "RGBA")
    if ov.segments:
        p0 = np.array([s[0] for s in ov.segments], np.float64)
        p1 = np.array([s[1] for s in ov.segments], np.float64)
        keep = np.ones(len(p0), bool)
        if not ortho:  # clip each segment to the part in front of the camera
            z0, z1 = (p0 - pos) @ fwd, (p1 - pos) @ fwd
            keep = (z0 > near) | (z1 > near)
            cut = near + 1e-6
            t0 = np.clip((cut - z0) / np.where(z1 != z0, z1 - z0, 1.0), 0.0, 1.0)
            t1 = np.clip((cut - z1) / np.where(z0 != z1, z0 - z1, 1.0), 0.0, 1.0)
            p0, p1 = (np.where((z0 <= near)[:, None], p0 + t0[:, None] * (p1 - p0), p0),
                      np.where((z1 <= near)[:, None], p1 + t1[:, None] * (p0 - p1), p1))
        q, _ = project(cam, np.concatenate([p0, p1]), w, h)
        n = len(p0)
        keep &= np.isfinite(q[:n]).all(1) & np.isfinite(q[n:]).all(1)
        cols = _rgba255([s[2] for s in ov.segments])
        # a run of segments that join end to start in one colour (a sensor ring, a
        # path) is one polyline: one call instead of one per segment
        joins = np.zeros(n, bool)
        if n > 1:
            joins[1:] = (keep[1:] & keep[:-1] & (np.abs(q[1:n] - q[n:2 * n - 1]) < 1e-6).all(1)
                         & np.array([cols[k] == cols[k - 1] for k in range(1, n)]))
        xy0, xy1 = q[:n].tolist(), q[n:].tolist()
        lw = max(1, int(round(ov.line_px)))
        line: list = []
        for k in np.flatnonzero(keep).tolist():
            if not joins[k]:
                if line:
                    d.line(line, fill=col, width=lw, joint="curve")
                line, col = [tuple(xy0[k])], cols[k]
            line.append(tuple(xy1[k]))
        if line:
            d.line(line, fill=col, width=lw, joint="curve")
    if ov.points:
        pts = np.array([p[0] for p in ov.points], np.float64)
        # pixels per metre at each dot: the projected offset of one metre sideways
        up = np.asarray(cam.up, np.float64)
        side = np.array([fwd[1] * up[2] - fwd[2] * up[1], fwd[2] * up[0] - fwd[0] * up[2],
                         fwd[0] * up[1] - fwd[1] * up[0]])
        side /= np.linalg.norm(side)
        q, depth = project(cam, np.concatenate([pts, pts + side]), w, h)
        n = len(pts)
        r = np.maximum(0.5, np.array([p[2] for p in ov.points], np.float64)
                       * np.linalg.norm(q[n:] - q[:n], axis=1))
        boxes = np.stack([q[:n, 0] - r, q[:n, 1] - r, q[:n, 0] + r, q[:n, 1] + r], 1).tolist()
        cols = _rgba255([p[1] for p in ov.points])
        ok = (depth[:n] > near) & np.isfinite(q[:n]).all(1) & np.isfinite(r)
        for k in np.flatnonzero(ok).tolist():
            d.rectangle(boxes[k], fill=cols[k])
    return np.array(img)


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


#: One entry of a frame's legend: label, colour (RGB or RGBA in [0, 1]) and how its
#: swatch is drawn: ``disc`` (a robot, a goal), ``square`` (an area), ``line`` (an
#: overlay segment), ``ring`` (a range circle) or ``dots`` (a trail).
LegendItem = tuple[str, tuple[float, ...], str]


def draw_legend(frame: np.ndarray, items: list[LegendItem], corner: str = "bottom-left"
                ) -> np.ndarray:
    """``items`` as a legend in a corner of ``frame`` (``bottom-left`` or
    ``bottom-right``): a swatch and a label per line, white on a dark band, in the style
    of :func:`draw_hud` (Pillow's default bitmap font)."""
    if not items:
        return frame
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    d = ImageDraw.Draw(img, "RGBA")
    h, w = frame.shape[:2]
    pad, step, sw = 4, 12, 12
    width = sw + 4 + max(int(d.textlength(label)) for label, _, _ in items)
    height = step * len(items)
    x0 = pad + 2 if corner == "bottom-left" else w - width - 2 * pad - 2
    y0 = h - height - 2 * pad - 2
    d.rectangle([x0 - pad, y0 - pad, x0 + width + pad, y0 + height + pad - 2],
                fill=(20, 20, 20, 220))
    for k, (label, rgba, shape) in enumerate(items):
        c = tuple(int(round(255 * float(v))) for v in tuple(rgba)[:3]) + (255,)
        y = y0 + step * k
        cx, cy = x0 + sw // 2, y + 5
        edge = (150, 150, 150, 255)  # (so that black reads on the dark band)
        if shape == "disc":
            d.ellipse([cx - 4, cy - 4, cx + 4, cy + 4], fill=c, outline=edge)
        elif shape == "square":
            d.rectangle([x0, cy - 4, x0 + sw - 2, cy + 4], fill=c, outline=edge)
        elif shape == "ring":
            d.ellipse([cx - 5, cy - 5, cx + 5, cy + 5], outline=c, width=1)
        elif shape == "dots":
            for dx in (-4, 0, 4):
                d.rectangle([cx + dx - 1, cy - 1, cx + dx + 1, cy + 1], fill=c)
        else:  # line
            d.line([x0, cy, x0 + sw - 2, cy], fill=c, width=2)
        d.text((x0 + sw + 4, y), label, fill=(255, 255, 255))
    return np.asarray(img)


#: Width (px) of the side panel a video frame gives its HUD and legend, so that
#: neither covers the scene (:func:`compose_frame`).
PANEL_WIDTH = 190


def scene_size(size: tuple[int, int] = VIDEO_SIZE) -> tuple[int, int]:
    """The scene's part of a ``size`` frame that carries a side panel."""
    return max(16, int(size[0]) - PANEL_WIDTH), int(size[1])


def content_box(frame: np.ndarray, dark: int = 8) -> tuple[int, int, int, int]:
    """``(y0, y1, x0, x1)``: the frame without its empty margins (rows and columns whose
    every pixel is darker than ``dark`` in all channels, the black a camera shows past
    the scene), the whole frame when nothing is empty. Computed on a video's first
    frame and kept for the rest, so the crop does not move."""
    lit = np.asarray(frame).max(axis=2) >= dark
    rows, cols = np.flatnonzero(lit.any(axis=1)), np.flatnonzero(lit.any(axis=0))
    if not len(rows) or not len(cols):
        return 0, frame.shape[0], 0, frame.shape[1]
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def compose_frame(scene: np.ndarray, size: tuple[int, int] = VIDEO_SIZE,
                  hud: list[str] | None = None, legend: list[LegendItem] | None = None
                  ) -> np.ndarray:
    """A video frame of ``size``: the scene fitted into the left part
    (:func:`scene_size`) and, on the right, a dark panel with the ``hud`` lines on top
    and the ``legend`` below them (Pillow's default font), so that the text covers no
    part of the scene. Without either, the scene fills the frame (:func:`fit_frame`)."""
    if not hud and not legend:
        return fit_frame(scene, size)
    from PIL import Image, ImageDraw

    w, h = int(size[0]), int(size[1])
    sw, sh = scene_size(size)
    out = np.zeros((h, w, 3), np.uint8)
    out[:, :sw] = fit_frame(scene, (sw, sh))
    out[:, sw:] = (24, 24, 24)
    img = Image.fromarray(out)
    d = ImageDraw.Draw(img)
    x, y, step = sw + 8, 8, 12
    for line in hud or ():
        d.text((x, y), line, fill=(255, 255, 255))
        y += step
    out = np.asarray(img)
    if legend:
        panel = np.ascontiguousarray(out[:, sw:])
        panel = draw_legend(panel, legend, corner="bottom-left")
        out = out.copy()
        out[:, sw:] = panel
    return out


def seen_colour(frame: np.ndarray, renderer: "SceneRenderer", xyz) -> tuple[float, float, float]:
    """The colour ``frame`` shows at world point ``xyz`` (the median of a 5 x 5 patch
    around its projection through the renderer's last camera): a legend swatch in the
    colour the render gives an element (lighting makes it lighter than its ``rgba``)."""
    h, w = frame.shape[:2]
    (q,), _ = project(renderer.camera(), [xyz], w, h)
    x, y = int(round(q[0])), int(round(q[1]))
    patch = frame[max(0, y - 2):y + 3, max(0, x - 2):x + 3].reshape(-1, 3)
    if not len(patch):
        return (0.5, 0.5, 0.5)
    return tuple(float(v) / 255.0 for v in np.median(patch, axis=0))


#: The frame rates a video may have, frames per second (``mjrescue video --fps``):
#: outside them ffmpeg cannot mux the stream (a rate of 1e-6 gives a duration beyond
#: MP4's time base) or the video plays faster than any player shows.
VIDEO_FPS_RANGE = (0.5, 240.0)


class VideoError(RuntimeError):
    """The encoder (ffmpeg) failed: the video was not written, the previous file stays."""


def check_fps(fps, where: str = "fps") -> float:
    """``fps`` as a float inside :data:`VIDEO_FPS_RANGE`, else a one-line ``ValueError``."""
    lo, hi = VIDEO_FPS_RANGE
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not lo <= float(fps) <= hi:
        raise ValueError(f"{where} must be a number of frames per second in [{lo:g}, {hi:g}], "
                         f"got {fps!r}")
    return float(fps)


class _FrameSink:
    """What :func:`mp4_writer` yields: ``append(frame)`` hands one frame to the encoder
    at once (None is skipped); ``frames`` counts those written."""

    def __init__(self, writer, path: Path):
        self._writer, self._path, self.frames = writer, path, 0

    def append(self, frame) -> None:
        if frame is None:
            return
        try:
            self._writer.append_data(np.asarray(frame, dtype=np.uint8))
        except OSError as err:  # ffmpeg died: imageio's message is ffmpeg's whole report
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise VideoError(f"video {self._path}: the encoder (ffmpeg) failed at frame "
                             f"{self.frames} ({first}); the previous file, if any, is kept")
        self.frames += 1


def _check_encoded(tmp: Path, frames: int, path: Path) -> None:
    """The encoded file holds ``frames`` frames (ffmpeg's own count), else :class:`VideoError`:
    imageio does not check the encoder's exit status."""
    import imageio_ffmpeg

    why = None
    if not tmp.exists() or tmp.stat().st_size == 0:
        why = "it wrote nothing"
    else:
        try:
            got, _ = imageio_ffmpeg.count_frames_and_secs(str(tmp))
        except (RuntimeError, OSError) as err:
            why = f"its output does not read back: {str(err).strip().splitlines()[0][:200]}"
        else:
            if got != frames:
                why = f"its output holds {got} of the {frames} frames"
    if why is not None:
        raise VideoError(f"video {path}: the encoder (ffmpeg) failed ({why}); the previous "
                         "file, if any, is kept")


@contextlib.contextmanager
def mp4_writer(path: str | Path, fps: float):
    """Stream RGB uint8 frames to an H.264 MP4 through imageio-ffmpeg, atomically.

    Yields a sink whose ``append(frame)`` encodes each frame as it comes (imageio's
    ``append_data``: no frame is kept in memory). The video goes to a temporary file
    next to ``path`` and is renamed over it only when the encoder wrote every frame
    (:func:`_check_encoded`; :mod:`mjrescue.models.atomic`): an interrupted or failed
    write (:class:`VideoError`) leaves no partial video and the previous one intact.
    ``fps`` must lie in :data:`VIDEO_FPS_RANGE`; no frame at all is a ``ValueError``.
    """
    import imageio.v2 as imageio

    fps = check_fps(fps)
    path = Path(path)
    with atomic_path(path) as tmp:
        w = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                               macro_block_size=8, ffmpeg_log_level="error")
        sink = _FrameSink(w, path)
        try:
            yield sink
        finally:
            # imageio's ``with`` leaves the writer open when the body raises, and ffmpeg
            # would then create the temporary file again after it was removed: close it
            # (ffmpeg exits) before atomic_path cleans up
            w.close()
        if not sink.frames:
            raise ValueError(f"write_mp4: no frames for {path}")
        _check_encoded(tmp, sink.frames, path)


def write_mp4(frames, path: str | Path, fps: float) -> Path:
    """Write RGB uint8 frames (any iterable: each is encoded as it comes) to an H.264
    MP4, atomically and checked (:func:`mp4_writer`)."""
    path = Path(path)
    with mp4_writer(path, fps) as video:
        for f in frames:
            video.append(f)
    return path


def write_png(frame: np.ndarray, path: str | Path) -> Path:
    """Write one RGB uint8 frame as PNG, atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    with atomic_path(path) as tmp:
        imageio.imwrite(tmp, np.asarray(frame, dtype=np.uint8), format="PNG")
    return path


class NotebookVideo:
    """Frames as an MP4 that a notebook shows inline (:func:`notebook_video`).

    Jupyter displays any object with ``_repr_html_``: here an HTML5 ``<video>`` element
    whose source is the MP4 itself, base64-encoded in the page (IPython's own
    ``display.Video(..., embed=True)`` embeds a video the same way), so nothing outside the
    notebook is needed to replay it. ``mp4`` holds the encoded bytes; :meth:`save`
    writes them to a file.
    """

    def __init__(self, mp4: bytes, frames: int, fps: float, width: int, height: int):
        self.mp4, self.frames, self.fps = mp4, frames, fps
        self.width, self.height = width, height

    def _repr_html_(self) -> str:
        import base64

        data = base64.b64encode(self.mp4).decode("ascii")
        return (f'<video width="{self.width}" height="{self.height}" controls loop '
                f'playsinline><source type="video/mp4" src="data:video/mp4;base64,{data}">'
                "</video>")

    def save(self, path: str | Path) -> Path:
        from mjrescue.models.atomic import atomic_write_bytes

        return atomic_write_bytes(Path(path), self.mp4)

    def __repr__(self) -> str:
        return (f"NotebookVideo({self.frames} frames at {self.fps:g} fps, "
                f"{self.width}x{self.height}, {len(self.mp4):,} bytes of MP4)")


def notebook_video(frames, fps: float = VIDEO_FPS) -> NotebookVideo:
    """RGB uint8 frames (e.g. ``env.render()`` of a ``render_mode="rgb_array"`` env,
    step by step) as a :class:`NotebookVideo`: the last expression of a notebook cell
    plays inline::

        env = formation_v0.parallel_env(render_mode="rgb_array")
        obs, _ = env.reset(seed=0)
        frames = [env.render()]
        while env.agents:
            obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
            frames.append(env.render())
        notebook_video(frames)

    Encoded by :func:`write_mp4` (H.264, checked frame count) into a temporary file."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="mjrescue-video-") as tmp:
        path = Path(tmp) / "video.mp4"
        shape = None
        count = 0

        def counted():
            nonlocal shape, count
            for f in frames:
                if f is not None:
                    shape = np.asarray(f).shape
                    count += 1
                yield f

        write_mp4(counted(), path, fps=fps)
        return NotebookVideo(path.read_bytes(), count, float(fps), int(shape[1]), int(shape[0]))
