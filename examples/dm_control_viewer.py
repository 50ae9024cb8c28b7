"""The physical evacuation task in dm_control's interactive viewer.

:func:`mjrescue.envs.dm_suite.load` gives a ``dm_env.Environment`` with a dm_control
``Physics``, so dm_control's viewer runs it as it runs its own suite: ``policy`` maps a
``TimeStep`` to an action, here every robot following its "exit sign": observation
entries 0-1, the unit vector towards the next cell of the shortest safe path (the
env's manual, ``EvacuationParallelEnv``, lists every entry).

    python examples/dm_control_viewer.py          # a window (needs a display)
    python examples/dm_control_viewer.py --fast   # no window: 50 steps of the same
                                                  # policy, printed (what make test runs)

Without a display (no ``DISPLAY``) the script runs as with ``--fast``. The viewer
needs ``MUJOCO_GL=glfw`` (set here before MuJoCo is imported when a window opens).
"""

import argparse
import os

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--fast", action="store_true", help="no window: 50 steps, printed")
args = parser.parse_args()
window = not args.fast and bool(os.environ.get("DISPLAY"))
if window:
    os.environ["MUJOCO_GL"] = "glfw"  # the viewer's window context

import numpy as np  # noqa: E402

from mjrescue.envs import dm_suite  # noqa: E402


def load():
    return dm_suite.load("evacuation", "simple", n_agents=2, seed=0)


def policy(time_step) -> np.ndarray:
    """Each robot follows its exit sign at full speed (rows of robots that left are
    ignored by the env)."""
    return np.asarray(time_step.observation["observations"][:, 0:2], np.float64)


if window:
    from dm_control import viewer

    viewer.launch(environment_loader=load, policy=policy)
else:
    env = load()
    ts = env.reset()
    total = np.zeros(2)
    for step in range(50):
        ts = env.step(policy(ts))
        total += ts.reward
        if ts.last():
            break
    print(f"{step + 1} steps without a window; return per robot {np.round(total, 2)}; "
          f"agent_0 at {np.round(env.physics.named.data.qpos[['agent_0/slide_x', 'agent_0/slide_y']], 2)}")
