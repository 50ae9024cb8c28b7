"""``render_mode="human"`` (a MuJoCo viewer window) for the physical envs, and frames
shown in a notebook (``notebook_video``).

The window test starts its own X server (Xvfb, Debian's ``xvfb`` package) and runs the
envs in a child process, which must open the window, draw every step, close it and
exit cleanly; it is skipped, saying so, where Xvfb is not installed.
"""

from __future__ import annotations

import base64
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mjrescue.envs import evacuation_v0, formation_v0
from mjrescue.envs.rendering import display_problem, notebook_video

XVFB = shutil.which("Xvfb")

_CHILD = textwrap.dedent("""
    import numpy as np
    import gymnasium as gym
    import mjrescue.envs
    from mjrescue.envs import evacuation_v0, formation_v0

    for make in (formation_v0.parallel_env, evacuation_v0.parallel_env):
        env = make(render_mode="human")
        obs, _ = env.reset(seed=0)
        viewer = env._viewer
        assert viewer is not None and viewer.is_running(), "no window after reset"
        for _ in range(3):
            env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert env.render() is None
        assert viewer.is_running(), "the window closed during the episode"
        assert viewer.viewer.user_scn.ngeom > 0, "the overlays were not drawn"
        env.close()
        assert not viewer.is_running(), "close() left the window open"
        print("window", env.metadata["name"])
    for gym_id in ("mjrescue/Formation-v0", "mjrescue/Evacuation-v0"):
        env = gym.make(gym_id, render_mode="human")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        assert env.unwrapped.par._viewer.is_running()
        env.close()
        print("window", gym_id)
    # a window never closed: the interpreter still exits cleanly (exit code 0)
    left_open = formation_v0.parallel_env(render_mode="human")
    left_open.reset(seed=0)
""")


@pytest.fixture
def xvfb_display():
    if XVFB is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb); the human "
                    "render mode needs a display to open its window")
    r, w = os.pipe()
    proc = subprocess.Popen([XVFB, "-displayfd", str(w), "-screen", "0", "800x600x24",
                             "-nolisten", "tcp"], pass_fds=(w,), stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as f:
        number = f.readline().strip()
    try:
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_human_mode_opens_a_window_under_xvfb(xvfb_display):
    env = {**os.environ, "DISPLAY": xvfb_display, "MUJOCO_GL": "egl"}
    env.pop("WAYLAND_DISPLAY", None)
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[:4] == [
        "window formation_v0", "window evacuation_v0", "window mjrescue/Formation-v0",
        "window mjrescue/Evacuation-v0"], out.stdout


@pytest.mark.parametrize("make", [formation_v0.parallel_env, evacuation_v0.parallel_env])
def test_human_mode_without_a_display_is_one_clear_error(make, monkeypatch):
    """MuJoCo's viewer ends the process when GLFW finds no display: the env says why
    first, as a RuntimeError."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = make(render_mode="human")
    with pytest.raises(RuntimeError, match="no display.*xvfb-run.*rgb_array"):
        env.reset(seed=0)
    env.close()
    monkeypatch.setenv("DISPLAY", ":987")  # an X display nobody serves
    assert "does not open" in display_problem()


def test_render_modes_are_declared():
    for make in (formation_v0.parallel_env, evacuation_v0.parallel_env):
        assert make().metadata["render_modes"] == ["rgb_array", "human"]
    with pytest.raises(ValueError, match="render_mode='window'"):
        formation_v0.parallel_env(render_mode="window")


def test_notebook_video_embeds_the_frames_as_mp4(tmp_path):
    import imageio_ffmpeg

    env = formation_v0.parallel_env(render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=0)
    frames = [env.render()]
    for _ in range(4):
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        frames.append(env.render())
    env.close()
    video = notebook_video(frames, fps=5)
    html = video._repr_html_()
    assert html.startswith('<video width="160" height="120" controls')
    data = html.split("base64,", 1)[1].split('"', 1)[0]
    assert base64.b64decode(data) == video.mp4
    path = video.save(tmp_path / "v.mp4")
    assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 5
    assert "5 frames at 5 fps, 160x120" in repr(video)
