"""Controllers for the physical evacuation scene (``evacuation_v0``).

``evac_guide``
    follows the env's guidance vector (the BFS shortest safe path, observation
    entries 0-1) at full speed: the scripted baseline and a solvability test.
:class:`QTableWaypointPolicy`
    a Q-table learnt on the grid layer (:mod:`mjrescue.agents.evacuation.tabular`) drives each
    robot cell to cell: in its current cell the robot takes the table's greedy move
    (ignoring moves that leave it in place), and a proportional controller steers it
    to the centre of the chosen cell; on arrival it asks the table again. With
    ``safe_corners`` a diagonal move past a danger corner is replaced by the safe
    orthogonal step first (the grid lets a point pass the corner; a robot of finite
    size tracking the diagonal would clip the danger area).
"""

from __future__ import annotations

import numpy as np

from mjrescue.envs.evacuation.grid import GridTask, encode_state
from mjrescue.models.evacuation.grid import N_ACTIONS, try_move

from ..controllers import register_controller
from .tabular import TabularQ


@register_controller("evac_guide", tasks=("evacuation_v0",))
def guide_controller(env):
    """Full speed along the guidance vector of the evacuation observation (an env
    built with ``guidance=False`` has no such vector: refused)."""
    if not getattr(getattr(env, "config", None), "guidance", True):
        raise ValueError("evac_guide follows the guidance vector, which an env with "
                         "guidance=false does not observe")

    def act(obs: dict) -> dict:
        return {a: np.clip(2.0 * np.asarray(obs[a][0:2], dtype=np.float64), -1.0, 1.0)
                .astype(np.float32) for a in env.agents}

    return act


class QTableWaypointPolicy:
    """Cell-to-cell waypoints from a grid Q-table (see the module docstring).

    ``task`` must be the grid task of the same layout (``make_task`` of an
    :class:`~mjrescue.envs.evacuation.grid.EvacuationGridConfig` with the env's
    layout and layout seed); robot ``i`` acts on ``learner.acting_table(i % n)``.
    """

    def __init__(self, env, task: GridTask, learner: TabularQ, gain: float = 3.0,
                 arrive: float = 0.15, safe_corners: bool = True):
        if (task.grid.nx, task.grid.ny) != (env.grid.nx, env.grid.ny):
            raise ValueError("the grid task and the env use different layouts")
        self.env = env
        self.task = task
        self.learner = learner
        self.gain = gain
        self.arrive = arrive
        self.safe_corners = safe_corners
        self.tables = [learner.acting_table(i % learner.n_agents) for i in range(env.n)]
        self.reset(env)

    def reset(self, env) -> None:
        self.env = env
        self.target: dict[int, tuple[int, int]] = {}
        self.moves = np.zeros(env.n, dtype=np.int64)

    def _choose(self, i: int, cx: int, cy: int) -> tuple[int, int]:
        g = self.task.grid
        mv = getattr(self.env, "mv_pos", np.zeros((0, 2), np.int64))
        s = encode_state(self.task.iparams, g.nx, g.ny, cx, cy,
                         np.asarray(mv, np.int64), self.task.mv_geom)
        row = self.tables[i][s]
        for a in np.argsort(-row, kind="stable"):
            nxt = try_move(self.task.blocked, cx, cy, int(a))
            if nxt == (cx, cy):
                continue
            x2, y2 = nxt
            if self.safe_corners and x2 != cx and y2 != cy:
                # a diagonal past a danger corner: a robot of finite size tracking the
                # diagonal would clip the danger area, so go round through the safe
                # orthogonal neighbour (one extra waypoint, same cell afterwards)
                d = g.danger
                if d[cy, x2] or d[y2, cx]:
                    for via in ((x2, cy), (cx, y2)):
                        if not d[via[1], via[0]] and not g.blocked[via[1], via[0]]:
                            return via
            return nxt
        return cx, cy  # pragma: no cover - every free cell has a free neighbour

    def __call__(self, obs: dict) -> dict:
        env = self.env
        pos = env.positions()
        out = {}
        for a in env.agents:
            i = env.agent_id[a]
            p = pos[i]
            cx, cy = env.grid.cell_of(float(p[0]), float(p[1]))
            tgt = self.target.get(i)
            if tgt is None:
                tgt = self._choose(i, cx, cy)
            centre = np.array(env.grid.centre(*tgt))
            if (cx, cy) == tuple(tgt) and np.linalg.norm(centre - p) < self.arrive:
                tgt = self._choose(i, cx, cy)
                self.moves[i] += 1
                centre = np.array(env.grid.centre(*tgt))
            self.target[i] = tgt
            out[a] = np.clip(self.gain * (centre - p), -1.0, 1.0).astype(np.float32)
        return out


assert N_ACTIONS == 8
