"""Tabular Q-learning for the multi-agent evacuation study, compiled with numba.

Three ways for ``n`` agents to hold their knowledge (``sharing``):

``independent``
    one table per agent; each agent updates and acts on its own (the study's
    "no collaboration": every agent is a single agent with a single Q-table).
``shared``
    ONE table; every agent updates it and acts on it (the study's Algorithm 2:
    "agents would examine the environment jointly and renew the same Q-table").
``summary``
    one table per agent, each agent updates its own, and every agent acts on the
    **summary table**, the element-wise mean of all tables (the study's
    "Each agent would update its own Q table, and the final Q-table would be the
    average of the two individual Q-learning tables").
``summary_target``
    as ``summary``, but the update bootstraps from the summary table too
    (``max_a' mean_t Q_t(s', a')``), so what one agent learnt flows into the other's
    targets.

The reports' ``collab`` condition is ``shared`` (see :mod:`mjrescue.train.reports.evacuation`).

Update (the study's eq. 8), per agent and step, on the agent's update table::

    Q(s, a) <- Q(s, a) + alpha * (r + gamma * max_a' Q(s', a') * (1 - terminal) - Q(s, a))

Exploration: epsilon-greedy with ``epsilon = eps0 * eps_decay ** episode``
(the study: 0.5 * 0.9999^episode); greedy ties are broken uniformly at random
(seeded) both while learning and in :func:`greedy_rollout`.
Time-limit truncation bootstraps (it is not a terminal state).

:func:`train` runs whole trials inside one compiled loop over episodes and steps. Three
kernels, the same random draws and arithmetic, so the same results bit for bit
(``tests/evacuation/test_tabular_kernels.py``, and values recorded before the kernels were split):

``world``
    steps the world with the env's own :func:`~mjrescue.envs.evacuation.grid.step_world`
    (and ``encode_state``, ``reset_threats``) one call at a time: the plain statement,
    kept as what the others are tested against.
``reference`` (rooms with moving threats: study 2, the airports)
    the same statements written out in the loop, moves and threat fits read from tables
    built with the grid's functions: no call in the loop takes an array (each
    ``step_world`` call with its 18 array arguments cost ~36 atomic reference-count
    updates, 42 % of the world kernel's time under ``perf``), about 3x faster.
``static`` (rooms without moving threats: study 1, Table 2)
    the whole world read from lookup tables (:func:`static_world`).

All kernels release the GIL; numba's random state is per thread, so trials may run in
threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mjrescue.envs.evacuation.grid import (
    EvacuationGridConfig,
    GridTask,
    make_task,
)

SHARING = ("independent", "shared", "summary", "summary_target")
_SHARING_CODE = {"independent": 0, "shared": 1, "summary": 2, "summary_target": 3}


@dataclass(frozen=True)
class QConfig:
    """Learner hyper-parameters (kept apart from the task config)."""

    alpha: float = 0.1
    """Learning rate (the study does not state it; the study-1 report uses 0.01)."""
    alpha_decay: float = 1.0
    """Per-episode decay of the learning rate in the compiled kernels: episode ``k`` learns
    with ``alpha * alpha_decay ** k`` (1 = constant, the study's eq. 8 as written; < 1
    lets the tables settle where a threat moves at random and one death shifts a
    value by ``alpha * 100``). :meth:`TabularQ.update` always uses ``alpha``."""
    gamma: float = 0.99
    """Discount factor (not stated in the study; the study-1 report uses 0.9)."""
    eps0: float = 0.5
    """Initial exploration rate (the study: 0.5)."""
    eps_decay: float = 0.9999
    """Per-episode decay of the exploration rate (the study: 0.9999)."""
    q_init: float = 0.0
    """Initial value of every table entry ("initialize Q(s, a) arbitrarily")."""

    def __post_init__(self) -> None:
        for key, lo, hi in (("alpha", 0.0, 1.0), ("alpha_decay", 0.0, 1.0), ("gamma", 0.0, 1.0),
                            ("eps0", 0.0, 1.0),
                            ("eps_decay", 0.0, 1.0)):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"QConfig.{key} must be in [{lo}, {hi}], got {v!r}")
        if not math.isfinite(self.q_init):
            raise ValueError(f"QConfig.q_init must be finite, got {self.q_init!r}")

    def epsilon(self, episode: int) -> float:
        return self.eps0 * self.eps_decay**episode


class TabularQ:
    """Q-tables of ``n_agents`` agents with an explicit sharing mode.

    ``tables`` holds the distinct tables (1 for ``shared``, ``n_agents`` otherwise);
    ``table(i)`` is the table agent ``i`` updates (the *same object* for every agent
    when shared); ``acting_table(i)`` is what agent ``i`` acts on (its own table, the
    shared one, or the summary mean).
    """

    def __init__(self, n_states: int, n_actions: int = 8, n_agents: int = 2,
                 sharing: str = "summary", config: QConfig | None = None):
        if sharing not in SHARING:
            raise ValueError(f"sharing must be one of {SHARING}, got {sharing!r}")
        if n_agents < 1 or n_states < 1 or n_actions < 1:
            raise ValueError("n_states, n_actions and n_agents must be >= 1")
        self.config = config or QConfig()
        self.sharing = sharing
        self.n_agents = n_agents
        n_tables = 1 if sharing == "shared" else n_agents
        self.q = np.full((n_tables, n_states, n_actions), self.config.q_init, dtype=np.float64)
        self.tables: tuple[np.ndarray, ...] = tuple(self.q[t] for t in range(n_tables))
        self._agent_table = tuple(self.tables[0 if sharing == "shared" else i]
                                  for i in range(n_agents))

    @property
    def sharing_code(self) -> int:
        return _SHARING_CODE[self.sharing]

    def table(self, i: int) -> np.ndarray:
        return self._agent_table[i]

    @property
    def summary_table(self) -> np.ndarray:
        """The element-wise mean of the tables (the study's collaborative table)."""
        return self.q.mean(axis=0)

    def acting_table(self, i: int) -> np.ndarray:
        if self.sharing in ("summary", "summary_target"):
            return self.summary_table
        return self.table(i)

    def act(self, i: int, state: int, epsilon: float, rng: np.random.Generator) -> int:
        """Epsilon-greedy action of agent ``i`` (random tie-break)."""
        n_actions = self.q.shape[2]
        if rng.random() < epsilon:
            return int(rng.integers(n_actions))
        if self.sharing in ("summary", "summary_target"):
            row = self.q[:, state, :].mean(axis=0)
        else:
            row = self.table(i)[state]
        best = np.flatnonzero(row == row.max())
        return int(best[rng.integers(len(best))])

    def update(self, i: int, s: int, a: int, r: float, s2: int, terminal: bool) -> float:
        """One Q-learning update of agent ``i``'s table; returns the TD error."""
        q = self.table(i)
        boot = self.q[:, s2, :].mean(axis=0) if self.sharing == "summary_target" else q[s2]
        target = r + (0.0 if terminal else self.config.gamma * boot.max())
        delta = target - q[s, a]
        q[s, a] += self.config.alpha * delta
        return float(delta)


from .tabular_kernels import (  # noqa: F401  (the kernels, compiled apart)
    _argmax_row,
    _train_kernel_world,
    _moving_tables,
    _mk_state,
    _mk_choose,
    _mk_reset,
    _mk_hit,
    _mk_learn,
    _train_kernel,
    _static_tables,
    _train_kernel_static,
    _greedy_kernel,
)


# ------------------------------------------------------------------ Python front end


KERNELS = ("auto", "reference", "static", "world")


def static_world(task: GridTask) -> tuple[np.ndarray, ...]:
    """Lookup tables of a task without moving threats, for :func:`_train_kernel_static`:
    ``trans`` (cells, 8), ``cell_state``, ``cell_event`` (cells,), ``rew_event`` (the
    reward of a step with event 0 / 1 / 2, summed as :func:`step_world` sums it) and
    ``start_cell`` (agents,). Built once per task and kept in ``task.extra``."""
    cached = task.extra.get("static_world")
    if cached is not None:
        return cached
    if len(task.mv_geom):
        raise ValueError("static_world needs a task without moving threats")
    ny, nx = task.blocked.shape
    trans = np.zeros((nx * ny, 8), dtype=np.int64)
    cell_state = np.zeros(nx * ny, dtype=np.int64)
    cell_event = np.zeros(nx * ny, dtype=np.int64)
    _static_tables(task.blocked, task.danger, task.exits, task.iparams,
                   np.zeros((0, 2), dtype=np.int64), task.mv_geom, trans, cell_state,
                   cell_event)
    step, death, exit_ = (float(v) for v in task.rparams)
    rew_event = np.array([step, step + death, step + exit_], dtype=np.float64)
    start_cell = (task.starts[:, 1] * nx + task.starts[:, 0]).astype(np.int64)
    out = (trans, cell_state, cell_event, rew_event, start_cell)
    task.extra["static_world"] = out
    return out


@dataclass
class TrainResult:
    """Per-episode records of one trial (arrays ``(episodes, n_agents)``) and the learner."""

    learner: TabularQ
    time_s: np.ndarray
    deaths: np.ndarray
    reward: np.ndarray
    exited: np.ndarray
    visits: np.ndarray
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)


def train(task: GridTask | EvacuationGridConfig, n_episodes: int, *, sharing: str = "summary",
          n_agents: int | None = None, config: QConfig | None = None, seed: int = 0,
          learner: TabularQ | None = None, start_episode: int = 0,
          kernel: str = "auto") -> TrainResult:
    """Run ``n_episodes`` of Q-learning for ``n_agents`` agents in one compiled loop.

    ``kernel`` (see the module docstring; all give the same results bit for bit):
    ``world`` steps the world with :func:`step_world` calls; ``reference`` runs the
    same statements written out in its loop (about 3x faster); ``static`` (only for
    tasks without moving threats, e.g. Table 2's rooms) reads the world from lookup
    tables (:func:`static_world`); ``auto`` (default) takes ``static`` where it
    applies, ``reference`` elsewhere.

    Metrics per episode and agent: ``time_s`` (moves = seconds walked until the agent
    exits, dies under the ``end`` rule, or the episode is truncated), ``deaths``,
    ``reward`` (undiscounted return) and ``exited``. ``visits`` counts the cells
    occupied after every move (for heat maps).
    """
    import time

    if isinstance(task, EvacuationGridConfig):
        task = make_task(task, n_agents)
    elif n_agents is not None and n_agents != task.n_agents:
        task = make_task(task.config, n_agents)
    n = task.n_agents
    if learner is None:
        learner = TabularQ(task.n_states, 8, n, sharing, config)
    if learner.n_agents != n or learner.q.shape[1] != task.n_states:
        raise ValueError("learner does not match the task (agents or states)")
    cfg = learner.config
    shape = (n_episodes, n)
    time_s = np.zeros(shape, dtype=np.int64)
    deaths = np.zeros(shape, dtype=np.int64)
    reward = np.zeros(shape, dtype=np.float64)
    exited = np.zeros(shape, dtype=np.bool_)
    visits = np.zeros(task.blocked.shape, dtype=np.int64)
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    static = len(task.mv_geom) == 0
    if kernel == "static" and not static:
        raise ValueError("kernel='static' needs a task without moving threats")
    if kernel == "auto":
        kernel = "static" if static else "reference"
    t0 = time.perf_counter()
    if kernel == "static":
        trans, cell_state, cell_event, rew_event, start_cell = static_world(task)
        _train_kernel_static(trans, cell_state, cell_event, rew_event, start_cell,
                             bool(task.iparams[0] == 0), learner.q, learner.sharing_code,
                             cfg.alpha, cfg.alpha_decay, cfg.gamma, cfg.eps0, cfg.eps_decay,
                             start_episode,
                             n_episodes, task.config.max_steps, int(seed) % (2**32), time_s,
                             deaths, reward, exited, visits.reshape(-1))
        return TrainResult(learner=learner, time_s=time_s, deaths=deaths, reward=reward,
                           exited=exited, visits=visits, wall_s=time.perf_counter() - t0)
    fn = _train_kernel_world if kernel == "world" else _train_kernel
    fn(task.blocked, task.danger, task.exits, task.starts, task.mv_geom, task.mv_path,
       task.mv_plen, task.mv_cands, task.rparams, task.iparams, learner.q,
       learner.sharing_code, cfg.alpha, cfg.alpha_decay, cfg.gamma, cfg.eps0, cfg.eps_decay,
       start_episode,
       n_episodes, task.config.max_steps, int(seed) % (2**32), time_s, deaths, reward,
       exited, visits)
    return TrainResult(learner=learner, time_s=time_s, deaths=deaths, reward=reward,
                       exited=exited, visits=visits, wall_s=time.perf_counter() - t0)


@dataclass(frozen=True)
class Rollout:
    steps: int
    exited: bool
    deaths: int
    reward: float
    path: np.ndarray  # (steps + 1, 2) cells


def greedy_rollout(task: GridTask, learner: TabularQ, agent: int = 0, seed: int = 0,
                   max_steps: int | None = None) -> Rollout:
    """Follow the greedy policy of agent ``agent`` (epsilon = 0) for one episode."""
    max_steps = task.config.max_steps if max_steps is None else max_steps
    path = np.zeros((max_steps + 1, 2), dtype=np.int64)
    steps, ok, deaths, total = _greedy_kernel(
        task.blocked, task.danger, task.exits, task.starts, task.mv_geom, task.mv_path,
        task.mv_plen, task.mv_cands, task.rparams, task.iparams, learner.q,
        learner.sharing_code, agent, max_steps, int(seed) % (2**32), path)
    return Rollout(int(steps), bool(ok), int(deaths), float(total), path[: steps + 1].copy())
