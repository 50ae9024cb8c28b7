"""The discrete evacuation layer (multi-agent evacuation study): ``mjrescue/EvacuationGrid-v0``.

``EvacuationGridEnv`` (Gymnasium, one agent) and ``EvacuationGridParallelEnv``
(PettingZoo, ``n_agents`` agents; ``from mjrescue.envs import evacuation_grid_v0``).
Both step the world through :func:`step_world`. The tabular learners' kernels
(:mod:`mjrescue.agents.evacuation.tabular`) either call it (the ``world`` kernel, and the
greedy rollouts) or repeat its rules from tables built with the same functions
(the lookup-table and moving-threat kernels), tested bit for bit against it, so a
table learnt in a kernel behaves the same in the env.

World
    A layout of :mod:`mjrescue.models.evacuation.layouts` rasterized into 1 m cells
    (:func:`mjrescue.models.evacuation.grid.rasterize`). **Time** is the study's: one move is
    one cell walked in one second, so an episode of ``T`` moves takes ``T`` s.

Threats
    Static threats are fixed danger areas (the 2 x 3 core and its one-cell ring).
    Moving ones move after the agents each step: ``path`` threats follow their
    cyclic cell path from its first cell, ``random`` ones start each episode at a
    random valid cell (its danger area clear of starts and exits) and try a random
    one of the 8 neighbouring cells each step (staying if it would overlap a
    blocked cell or leave the grid). All draws come from ``self.np_random``.

The manual of each env (action, observation, reward, episode end, arguments) is
its class docstring, as Gymnasium's own envs carry theirs (e.g.
``gymnasium.envs.classic_control.cartpole.CartPoleEnv``): :class:`EvacuationGridEnv`
and :class:`EvacuationGridParallelEnv`; the two share it but for the agent count.

Version history
    v0: initial release.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium
import numba
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mjrescue.models.evacuation.layouts import LAYOUTS, get_layout
from mjrescue.models.evacuation.grid import DX, DY, Grid, in_rect, rasterize, rect_fits, rect_offset, try_move

from ..base import validate_action
from ..config import make_config

RULES = ("restart", "end")
#: Old names of the rules, still accepted.
RULE_ALIASES = {"study1": "end", "study2": "restart"}
OBS_MODES = ("cell", "distance", "distances")
_OBS_CODE = {"cell": 0, "distance": 1, "distances": 2}
# Per-layout defaults: the study's state for each room.
_DEFAULT_OBS = {"simple": "cell", "complex": "cell", "study2": "distances",
                "study2_centre": "distance"}

EVENT_NONE, EVENT_DEATH, EVENT_EXIT = 0, 1, 2


@dataclass(frozen=True)
class EvacuationGridConfig:
    """Configuration of the evacuation grid task.

    Limits (a ``ValueError`` names the field beyond them): ``n_agents`` <= 1024,
    ``max_steps`` <= 1 000 000, ``render_cell_px`` <= 64, ``obs_radius`` <= 10.
    """

    layout: str = "simple"
    """One of ``simple``, ``complex``, ``study2``, ``airport_pier``, ``airport_linear``,
    ``airport_satellite`` (:data:`mjrescue.models.evacuation.layouts.LAYOUTS`)."""
    layout_seed: int = 0
    """Seed of the threat placement (0 = the canonical layout of the reports)."""
    n_agents: int = 2
    """Agents of the parallel env (the Gymnasium env always has one)."""
    rules: str = "auto"
    """``restart`` (a death sends the agent back to its start and the episode goes on),
    ``end`` (a death ends the agent's episode), their old names ``study2`` / ``study1``,
    or ``auto`` (= ``restart``; see :class:`EvacuationGridEnv` for the sentences and
    the table value each rule rests on)."""
    obs: str = "auto"
    """``cell``, ``distance`` or ``distances`` (see :class:`EvacuationGridEnv`); ``auto``:
    ``cell`` for the static rooms, ``distances`` (the study's state) in the study-2
    room, ``distance`` where a threat moves elsewhere."""
    obs_radius: int = 2
    """Half width R of the moving-threat window of the ``distance`` state, cells."""
    max_steps: int = 1000
    """Moves (= seconds) before truncation."""
    step_reward: float = -1.0
    """Reward of every move."""
    death_reward: float = -100.0
    """Added on a death / collision."""
    exit_reward: float = 100.0
    """Added on reaching an exit."""
    render_cell_px: int = 16
    """Pixels per cell of rgb_array frames."""

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {self.layout!r}")
        valid = RULES + tuple(RULE_ALIASES) + ("auto",)
        if self.rules not in valid:
            raise ValueError(f"rules must be one of {valid}, got {self.rules!r}")
        if self.obs not in OBS_MODES + ("auto",):
            raise ValueError(f"obs must be one of {OBS_MODES + ('auto',)}, got {self.obs!r}")
        for key, lo in (("n_agents", 1), ("max_steps", 1), ("render_cell_px", 2),
                        ("obs_radius", 0), ("layout_seed", 0)):
            v = getattr(self, key)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
                raise ValueError(f"{key} must be an integer >= {lo}, got {v!r}")
        for key, hi in (("n_agents", 1024), ("max_steps", 1_000_000), ("render_cell_px", 64),
                        ("obs_radius", 10)):
            if getattr(self, key) > hi:
                raise ValueError(f"{key} must be <= {hi}, got {getattr(self, key)!r}")
        for key in ("step_reward", "death_reward", "exit_reward"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"{key} must be a finite number, got {v!r}")

    @property
    def resolved_rules(self) -> str:
        """``restart`` or ``end`` (``auto`` and the old names resolved)."""
        return "restart" if self.rules == "auto" else RULE_ALIASES.get(self.rules, self.rules)

    @property
    def resolved_obs(self) -> str:
        return _DEFAULT_OBS.get(self.layout, "distance") if self.obs == "auto" else self.obs


@dataclass
class GridTask:
    """The compiled arrays of one task: what :func:`step_world` and the kernels read."""

    config: EvacuationGridConfig
    grid: Grid
    blocked: np.ndarray
    danger: np.ndarray
    exits: np.ndarray
    starts: np.ndarray  # (n_agents, 2)
    mv_geom: np.ndarray  # (K, 4): w, h, margin, kind (1 path, 2 random)
    mv_path: np.ndarray  # (K, L, 2)
    mv_plen: np.ndarray  # (K,)
    mv_cands: np.ndarray  # (C, 2) valid random starts (shared by all random threats)
    rparams: np.ndarray  # step, death, exit rewards
    iparams: np.ndarray  # on_death (0 end, 1 restart), obs (0 cell, 1 distance), R, tx, ty
    n_states: int = 0
    n_actions: int = 8
    extra: dict = field(default_factory=dict)

    @property
    def n_agents(self) -> int:
        return len(self.starts)


def make_task(config: EvacuationGridConfig, n_agents: int | None = None) -> GridTask:
    """Rasterize the layout of ``config`` and pack it for :func:`step_world`."""
    n = config.n_agents if n_agents is None else n_agents
    scene = get_layout(config.layout, seed=config.layout_seed, n_agents=max(n, 1))
    grid = rasterize(scene)
    K = len(grid.moving)
    L = max([len(m.path) for m in grid.moving] + [1])
    mv_geom = np.zeros((K, 4), dtype=np.int64)
    mv_path = np.zeros((K, L, 2), dtype=np.int64)
    mv_plen = np.zeros(K, dtype=np.int64)
    for k, m in enumerate(grid.moving):
        mv_geom[k] = (m.w, m.h, m.margin, 1 if m.kind == "path" else 2)
        if m.kind == "path":
            mv_path[k, : len(m.path)] = m.path
            mv_plen[k] = len(m.path)
        else:
            mv_path[k, 0] = (m.x, m.y)
            mv_plen[k] = 1
    cands = _random_threat_candidates(grid, mv_geom)
    tx, ty = grid.target
    obs = config.resolved_obs
    R = config.obs_radius
    iparams = np.array([1 if config.resolved_rules == "restart" else 0,
                        _OBS_CODE[obs], R, tx, ty], dtype=np.int64)
    if obs == "cell":
        n_states = grid.nx * grid.ny
    elif obs == "distances":
        D = max(grid.nx, grid.ny)
        n_states = D * (D + 1)
    else:
        n_states = (2 * grid.nx - 1) * (2 * grid.ny - 1) * ((2 * R + 1) ** 2 + 1)
    return GridTask(
        config=config, grid=grid, blocked=grid.blocked.copy(), danger=grid.danger.copy(),
        exits=grid.exits.copy(), starts=grid.starts[:n].copy(), mv_geom=mv_geom,
        mv_path=mv_path, mv_plen=mv_plen, mv_cands=cands,
        rparams=np.array([config.step_reward, config.death_reward, config.exit_reward],
                         dtype=np.float64),
        iparams=iparams, n_states=int(n_states),
    )


def _random_threat_candidates(grid: Grid, mv_geom: np.ndarray) -> np.ndarray:
    """Lower-left cells where a random threat may start: on free cells, danger clear of
    every start and exit (sized by the first random threat)."""
    rnd = [g for g in mv_geom if g[3] == 2]
    if not rnd:
        return np.zeros((1, 2), dtype=np.int64)
    w, h, m, _ = (int(v) for v in rnd[0])
    out = []
    keep = np.argwhere(grid.exits)[:, ::-1].tolist() + grid.starts.tolist()
    for y in range(grid.ny):
        for x in range(grid.nx):
            if not rect_fits(grid.blocked, x, y, w, h):
                continue
            if any(in_rect(kx, ky, x, y, w, h, m) for kx, ky in keep):
                continue
            out.append((x, y))
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


# ------------------------------------------------------------------ compiled world


@numba.njit(cache=True)
def encode_state(iparams, nx, ny, x, y, mv_pos, mv_geom):
    """The state index of an agent at ``(x, y)`` (the observation of
    :class:`EvacuationGridEnv`)."""
    if iparams[1] == 0:
        return y * nx + x
    if iparams[1] == 2:
        D = max(nx, ny)
        d_t = max(abs(iparams[3] - x), abs(iparams[4] - y))
        d_o = D
        for k in range(mv_pos.shape[0]):
            ox, oy = rect_offset(x, y, mv_pos[k, 0], mv_pos[k, 1], mv_geom[k, 0], mv_geom[k, 1])
            d_o = min(d_o, max(abs(ox), abs(oy)))
        return d_t * (D + 1) + d_o
    R = iparams[2]
    dx = iparams[3] - x + nx - 1
    dy = iparams[4] - y + ny - 1
    i_target = dx * (2 * ny - 1) + dy
    width = 2 * R + 1
    nb = width * width + 1
    bucket = nb - 1
    best = 1 << 30
    for k in range(mv_pos.shape[0]):
        ox, oy = rect_offset(x, y, mv_pos[k, 0], mv_pos[k, 1], mv_geom[k, 0], mv_geom[k, 1])
        d = max(abs(ox), abs(oy))
        if d <= R and d < best:
            best = d
            bucket = (ox + R) * width + (oy + R)
    return i_target * nb + bucket


@numba.njit(cache=True)
def _hit(danger, x, y, mv_pos, mv_geom):
    if danger[y, x]:
        return True
    for k in range(mv_pos.shape[0]):
        if in_rect(x, y, mv_pos[k, 0], mv_pos[k, 1], mv_geom[k, 0], mv_geom[k, 1],
                   mv_geom[k, 2]):
            return True
    return False


@numba.njit(cache=True)
def step_world(blocked, danger, exits, starts, mv_geom, mv_path, mv_plen, rparams, iparams,
               pos, active, mv_pos, mv_phase, actions, dirs, rew, event, old):
    """Advance the world by one step, in place.

    Active agents move (``actions``), then moving threats move (``dirs``: the random
    direction of each ``random`` threat, drawn by the caller), then each moved agent
    is checked for death (danger area before or after the threats moved) and exit.
    ``rew`` and ``event`` (0 none, 1 death, 2 exit) are written per agent; a dead
    agent under the ``restart`` rule is put back on its start. ``old`` is a scratch array
    shaped like ``mv_pos`` (no allocation inside the hot loop).
    """
    n = pos.shape[0]
    for i in range(n):
        rew[i] = 0.0
        event[i] = 0
        if active[i]:
            x2, y2 = try_move(blocked, pos[i, 0], pos[i, 1], actions[i])
            pos[i, 0] = x2
            pos[i, 1] = y2
    for k in range(mv_pos.shape[0]):
        old[k, 0] = mv_pos[k, 0]
        old[k, 1] = mv_pos[k, 1]
    for k in range(mv_pos.shape[0]):
        if mv_geom[k, 3] == 1:
            mv_phase[k] = (mv_phase[k] + 1) % mv_plen[k]
            mv_pos[k, 0] = mv_path[k, mv_phase[k], 0]
            mv_pos[k, 1] = mv_path[k, mv_phase[k], 1]
        else:
            d = dirs[k]
            nxp = mv_pos[k, 0] + DX[d]
            nyp = mv_pos[k, 1] + DY[d]
            if rect_fits(blocked, nxp, nyp, mv_geom[k, 0], mv_geom[k, 1]):
                mv_pos[k, 0] = nxp
                mv_pos[k, 1] = nyp
    for i in range(n):
        if not active[i]:
            continue
        x = pos[i, 0]
        y = pos[i, 1]
        rew[i] = rparams[0]
        if _hit(danger, x, y, old, mv_geom) or _hit(danger, x, y, mv_pos, mv_geom):
            rew[i] += rparams[1]
            event[i] = 1
            if iparams[0] == 1:
                pos[i, 0] = starts[i, 0]
                pos[i, 1] = starts[i, 1]
        elif exits[y, x]:
            rew[i] += rparams[2]
            event[i] = 2


@numba.njit(cache=True)
def reset_threats(mv_geom, mv_path, mv_cands, mv_pos, mv_phase, picks):
    """Put moving threats on their episode start (``picks[k]``: index into ``mv_cands``)."""
    for k in range(mv_pos.shape[0]):
        mv_phase[k] = 0
        if mv_geom[k, 3] == 1:
            mv_pos[k, 0] = mv_path[k, 0, 0]
            mv_pos[k, 1] = mv_path[k, 0, 1]
        else:
            mv_pos[k, 0] = mv_cands[picks[k], 0]
            mv_pos[k, 1] = mv_cands[picks[k], 1]


# ------------------------------------------------------------------ rendering

_COLOURS = {
    "free": (245, 245, 240),
    "blocked": (70, 70, 80),
    "danger": (150, 200, 240),
    "core": (20, 60, 160),
    "exit": (40, 180, 70),
    "threat": (220, 40, 30),
    "grid": (215, 215, 210),
}
_AGENT_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189),
                  (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34))


def draw_grid(task: GridTask, pos: np.ndarray, active: np.ndarray, mv_pos: np.ndarray,
              cell_px: int = 16, trail: np.ndarray | None = None) -> np.ndarray:
    """An ``(ny * px, nx * px, 3)`` uint8 picture of the grid, north up."""
    g = task.grid
    img = np.empty((g.ny, g.nx, 3), dtype=np.uint8)
    img[:] = _COLOURS["free"]
    img[g.danger] = _COLOURS["danger"]
    img[g.core] = _COLOURS["core"]
    img[g.exits] = _COLOURS["exit"]
    img[g.blocked] = _COLOURS["blocked"]
    for k in range(len(mv_pos)):
        w, h, m, _ = task.mv_geom[k]
        x0, y0 = mv_pos[k]
        ys = slice(max(y0 - m, 0), min(y0 + h + m, g.ny))
        xs = slice(max(x0 - m, 0), min(x0 + w + m, g.nx))
        img[ys, xs] = np.where(task.blocked[ys, xs, None], img[ys, xs], _COLOURS["danger"])
        img[y0: y0 + h, x0: x0 + w] = _COLOURS["threat"]
    if trail is not None:
        for x, y in trail:
            img[y, x] = (255, 220, 120)
    big = np.repeat(np.repeat(img, cell_px, axis=0), cell_px, axis=1)
    big[::cell_px, :] = _COLOURS["grid"]
    big[:, ::cell_px] = _COLOURS["grid"]
    q = max(cell_px // 5, 1)
    for i, (x, y) in enumerate(pos):
        if not active[i]:
            continue
        c = _AGENT_COLOURS[i % len(_AGENT_COLOURS)]
        off = (i % 2) * q
        big[y * cell_px + q + off: (y + 1) * cell_px - q + off - (q if i % 2 else 0),
            x * cell_px + q: (x + 1) * cell_px - q] = c
    return np.ascontiguousarray(big[::-1])


# ------------------------------------------------------------------ the simulation


#: The manual both grid envs share (their class docstrings): action, observation,
#: reward and episode end, per agent
_GRID_MANUAL = """    Action (per agent)
        ``Discrete(8)``: 0 E, 1 NE, 2 N, 3 NW, 4 W, 5 SW, 6 S, 7 SE (one cell). A move
        into a wall, an obstacle or off the grid, or a diagonal cutting a blocked
        corner, leaves the agent in place (and still costs the step).

    Observation (per agent)
        ``Discrete(n_states)``, a state index for tabular learners:

        ``obs="cell"`` (study 1)
            ``y * nx + x``, the agent's cell.
        ``obs="distances"`` (study 2 as written: "the state status is agent location,
        measured by the distance between the agent and the target and the distance between
        the agent and the moving obstacle")
            ``d_target * (D + 1) + d_threat``: ``d_target`` the Chebyshev distance (moves on
            an empty grid) from the agent to the target cell, ``d_threat`` the Chebyshev
            distance to the nearest cell of the nearest moving threat, clipped to
            ``D = max(nx, ny)`` (also its value when no threat moves); ``n_states =
            max(nx, ny) * (D + 1)``. Many cells share a state.
        ``obs="distance"`` (signed offsets, richer than the study's state)
            ``i_target * n_buckets + i_threat``. ``i_target`` indexes the offset
            ``(dx, dy) = target - agent`` in cells, ``dx`` in ``[-(nx-1), nx-1]``,
            ``dy`` in ``[-(ny-1), ny-1]`` (``(dx + nx - 1) * (2 ny - 1) + dy + ny - 1``).
            ``i_threat`` indexes the offset from the agent to the nearest cell of the
            nearest moving threat, clipped to a window of ``obs_radius`` cells:
            ``(ox + R) * (2R + 1) + oy + R`` when ``max(|ox|, |oy|) <= R``, else the
            "far" bucket ``(2R + 1)^2``; ``n_buckets = (2R + 1)^2 + 1``.

    Rewards (per agent and step, terms in ``info``)
        ``reward_step`` = ``step_reward`` (default -1) every move; ``reward_death`` =
        ``death_reward`` (default -100) on entering a danger area (or being reached by
        a moving one: checked against the threat's cells before and after it moves);
        ``reward_exit`` = ``exit_reward`` (default +100) on reaching an exit cell.
        The study gives no reward values; these are ours (the death penalty is large
        enough that ending an episode by dying never beats walking, and the exit
        reward is felt 30-40 moves away with a discount of 0.99).

    Episode end
        ``rules="restart"`` (the default everywhere): a death sends the agent back to its
        start cell and its episode goes on (``info["deaths"]`` counts them). Study 2 states
        it ("once the moving agent collides the red area, the agent will go back to the
        beginning point"), and study 1's own Table 2 needs it: the complex room without
        collaboration averages 2.466 deaths per episode, more than one, which a rule ending
        the episode at the first death cannot give. ``rules="end"``: a death terminates the
        agent (a reading of study 1's "the number the agent touched the threat and died";
        the earlier default of the study-1 rooms, kept as an option). ``study1`` and
        ``study2`` are the old names of ``end`` and ``restart``. Reaching an exit
        terminates the agent. All agents are truncated after ``max_steps`` moves.

    Info (per agent and step)
        ``cell`` ``(x, y)``, the reward terms ``reward_step``, ``reward_death``,
        ``reward_exit``, ``died``, ``exited`` (this step), ``deaths`` (this episode)
        and ``time_s`` (the agent's time so far, s).

    World and threats
        see :mod:`mjrescue.envs.evacuation.grid` (cells of 1 m, one move a second;
        static and moving threats).
"""

_GRID_ARGUMENTS = """
    Arguments
        ``config``: an :class:`EvacuationGridConfig`, or its fields as keyword
        arguments (``layout``, ``layout_seed``, ``rules``, ``obs``, ``obs_radius``,
        ``max_steps``, ``step_reward``, ``death_reward``, ``exit_reward``,
        ``render_cell_px``{extra}); ``render_mode``: ``None`` or ``"rgb_array"``, which
        draws the grid (dark grey walls, light blue danger ring, dark blue threat
        cores as in the study's figures, green exit, red moving threats, coloured
        agents). Bad values raise one ``ValueError`` naming the field.

    Version history
        v0: initial release.
"""


class _GridSim:
    """State and stepping shared by the Gymnasium and PettingZoo forms."""

    def __init__(self, config: EvacuationGridConfig, n_agents: int):
        self.config = config
        self.task = make_task(config, n_agents)
        t = self.task
        self.n = n_agents
        self.pos = t.starts.copy()
        self.active = np.ones(n_agents, dtype=np.bool_)
        K = len(t.mv_geom)
        self.mv_pos = np.zeros((K, 2), dtype=np.int64)
        self.mv_phase = np.zeros(K, dtype=np.int64)
        self._old = np.zeros((K, 2), dtype=np.int64)
        self.rew = np.zeros(n_agents)
        self.event = np.zeros(n_agents, dtype=np.int64)
        self.t = 0
        self.deaths = np.zeros(n_agents, dtype=np.int64)
        self.returns = np.zeros(n_agents)
        self.time_s = np.zeros(n_agents, dtype=np.int64)

    def reset(self, rng: np.random.Generator) -> None:
        t = self.task
        self.pos[:] = t.starts
        self.active[:] = True
        picks = rng.integers(len(t.mv_cands), size=len(t.mv_geom)).astype(np.int64)
        reset_threats(t.mv_geom, t.mv_path, t.mv_cands, self.mv_pos, self.mv_phase, picks)
        self.t = 0
        self.deaths[:] = 0
        self.returns[:] = 0
        self.time_s[:] = 0

    def state(self, i: int) -> np.int64:
        # A fresh numpy scalar per call (never a cached small Python int), so no two
        # observations are the same object.
        g = self.task.grid
        return np.int64(encode_state(self.task.iparams, g.nx, g.ny, int(self.pos[i, 0]),
                                int(self.pos[i, 1]), self.mv_pos, self.task.mv_geom))

    def step(self, actions: np.ndarray, rng: np.random.Generator) -> None:
        t = self.task
        dirs = rng.integers(8, size=len(t.mv_geom)).astype(np.int64)
        moved = self.active.copy()
        step_world(t.blocked, t.danger, t.exits, t.starts, t.mv_geom, t.mv_path, t.mv_plen,
                   t.rparams, t.iparams, self.pos, self.active, self.mv_pos, self.mv_phase,
                   actions.astype(np.int64), dirs, self.rew, self.event, self._old)
        self.t += 1
        self.time_s += moved
        self.returns += self.rew
        self.deaths += self.event == EVENT_DEATH

    def info(self, i: int) -> dict:
        c = self.config
        ev = int(self.event[i])
        return {
            "cell": (int(self.pos[i, 0]), int(self.pos[i, 1])),
            "reward_step": c.step_reward if self.t > 0 else 0.0,
            "reward_death": c.death_reward if ev == EVENT_DEATH else 0.0,
            "reward_exit": c.exit_reward if ev == EVENT_EXIT else 0.0,
            "died": ev == EVENT_DEATH,
            "exited": ev == EVENT_EXIT,
            "deaths": int(self.deaths[i]),
            "time_s": float(self.time_s[i]),
        }

    def render(self) -> np.ndarray:
        return draw_grid(self.task, self.pos, self.active, self.mv_pos,
                         self.config.render_cell_px)


def _env_config(config: EvacuationGridConfig | None, render_mode: str | None,
                kwargs: dict) -> EvacuationGridConfig:
    """Both envs' config from ``config`` and keyword arguments, then the check of
    ``render_mode`` (``None`` or ``"rgb_array"``)."""
    out = make_config(EvacuationGridConfig, config, **kwargs)
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
    return out


class _GridInvariants:
    def invariants(self) -> list[str]:
        """Every start cell has a path to an exit through the walls (danger aside);
        empty when all is well."""
        from mjrescue.models.evacuation.grid import UNREACHABLE, distance_map

        grid = self.task.grid
        dist = distance_map(grid, avoid_danger=False)
        return [f"start cell ({x}, {y}) has no path to an exit" for x, y in grid.starts
                if dist[y, x] == UNREACHABLE]


class EvacuationGridEnv(_GridInvariants, gymnasium.Env):
    __doc__ = """One agent evacuating a grid layout: ``mjrescue/EvacuationGrid-v0``.

    ``gymnasium.make("mjrescue/EvacuationGrid-v0", layout="complex")``. The agent
    starts in the layout's start cell; ``reset`` returns its state and info, ``step``
    its state, reward, ``terminated``, ``truncated`` and info.

""" + _GRID_MANUAL + _GRID_ARGUMENTS.format(extra="; ``n_agents`` is ignored: one agent")

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(self, config: EvacuationGridConfig | None = None, *,
                 render_mode: str | None = None, **kwargs):
        self.config = _env_config(config, render_mode, kwargs)
        self.render_mode = render_mode
        self._sim = _GridSim(self.config, 1)
        self.task = self._sim.task
        self.observation_space = spaces.Discrete(self.task.n_states)
        self.action_space = spaces.Discrete(8)
        self._live = False  # an episode is in progress (reset, not yet ended)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._sim.reset(self.np_random)
        self._live = True
        return self._sim.state(0), self._sim.info(0)

    def step(self, action):
        if not self._live or not self._sim.active[0]:
            raise RuntimeError("step() before reset() or after the episode ended (terminated "
                               "or truncated); call reset()")
        a = int(validate_action(self.action_space, action, "agent_0"))
        self._sim.step(np.array([a]), self.np_random)
        ev = int(self._sim.event[0])
        terminated = ev == EVENT_EXIT or (ev == EVENT_DEATH and self.task.iparams[0] == 0)
        if terminated:
            self._sim.active[0] = False
        truncated = (not terminated) and self._sim.t >= self.config.max_steps
        if terminated or truncated:
            self._live = False
        return (self._sim.state(0), float(self._sim.rew[0]), terminated, truncated,
                self._sim.info(0))

    def render(self):
        if self.render_mode == "rgb_array":
            return self._sim.render()
        return None


class EvacuationGridParallelEnv(_GridInvariants, ParallelEnv):
    __doc__ = """``n_agents`` agents evacuating together (PettingZoo parallel API).

    ``from mjrescue.envs import evacuation_grid_v0; evacuation_grid_v0.parallel_env()``.
    Agents ``agent_0 .. agent_{n-1}`` all start in the layout's start cell and move at
    once; they do not block each other (the study's agents share cells). An agent
    leaves ``agents`` when it terminates (exits, or dies under the ``end`` rule);
    ``reset`` and ``step`` return dicts keyed by agent.

""" + _GRID_MANUAL + _GRID_ARGUMENTS.format(extra=", ``n_agents`` (1-1024)")

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8, "name": "evacuation_grid_v0"}

    def __init__(self, config: EvacuationGridConfig | None = None, *,
                 render_mode: str | None = None, **kwargs):
        self.config = _env_config(config, render_mode, kwargs)
        self.render_mode = render_mode
        n = self.config.n_agents
        self._sim = _GridSim(self.config, n)
        self.task = self._sim.task
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = spaces.Discrete(self.task.n_states)
        self._act_space = spaces.Discrete(8)
        self._observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self._action_spaces = {a: self._act_space for a in self.possible_agents}
        self._np_random: np.random.Generator | None = None

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, _ = gymnasium.utils.seeding.np_random()
        return self._np_random

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, _ = gymnasium.utils.seeding.np_random(seed)
        self._sim.reset(self.np_random)
        self.agents = list(self.possible_agents)
        obs = {a: self._sim.state(i) for i, a in enumerate(self.possible_agents)}
        infos = {a: self._sim.info(i) for i, a in enumerate(self.possible_agents)}
        return obs, infos

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() before reset() or after the episode ended; call "
                               "reset()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        extra = sorted(set(actions) - set(self.agents))
        if extra:
            raise ValueError(f"actions given for agents that are not active: {extra}")
        acts = np.zeros(self._sim.n, dtype=np.int64)
        for a in self.agents:
            if a not in actions:
                raise ValueError(f"missing action for agent {a!r}")
            acts[self._index[a]] = int(validate_action(self._act_space, actions[a], a))
        self._sim.step(acts, self.np_random)
        on_death_end = self.task.iparams[0] == 0
        trunc_all = self._sim.t >= self.config.max_steps
        obs, rew, term, trunc, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            i = self._index[a]
            ev = int(self._sim.event[i])
            terminated = ev == EVENT_EXIT or (ev == EVENT_DEATH and on_death_end)
            obs[a] = self._sim.state(i)
            rew[a] = float(self._sim.rew[i])
            term[a] = terminated
            trunc[a] = (not terminated) and trunc_all
            infos[a] = self._sim.info(i)
        for a in list(self.agents):
            if term[a] or trunc[a]:
                self._sim.active[self._index[a]] = False
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        return obs, rew, term, trunc, infos

    def render(self):
        if self.render_mode == "rgb_array":
            return self._sim.render()
        return None

    @property
    def state_space(self) -> spaces.Box:
        """The space of :meth:`state`: ``(x, y)`` cells of the grid, one pair per agent and
        per moving threat."""
        ny, nx = self.task.blocked.shape
        pairs = len(self.possible_agents) + len(self.task.mv_path)
        high = np.tile(np.array([nx - 1, ny - 1], np.int64), pairs)
        return spaces.Box(np.zeros_like(high), high, dtype=np.int64)

    def state(self) -> np.ndarray:
        """Global state: agents' cells then moving threats' cells, flattened."""
        return np.concatenate([self._sim.pos.ravel(), self._sim.mv_pos.ravel()]).astype(np.int64)

    def close(self):
        pass


def parallel_env(render_mode: str | None = None, **kwargs) -> EvacuationGridParallelEnv:
    """``EvacuationGridParallelEnv(**kwargs)`` (keyword arguments: config fields)."""
    return EvacuationGridParallelEnv(render_mode=render_mode, **kwargs)
