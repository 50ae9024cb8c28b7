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

import numba
import numpy as np

from mjrescue.envs.evacuation.grid import (
    EvacuationGridConfig,
    GridTask,
    encode_state,
    make_task,
    reset_threats,
    step_world,
)
from mjrescue.models.evacuation.grid import DX, DY, in_rect, rect_fits, rect_offset, try_move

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


# ------------------------------------------------------------------ compiled kernels


@numba.njit(cache=True)
def _argmax_row(q, sharing, tbl, s, random_ties):
    A = q.shape[2]
    T = q.shape[0]
    best = -1e300
    count = 0
    choice = 0
    for a in range(A):
        if sharing >= 2:
            v = 0.0
            for t in range(T):
                v += q[t, s, a]
            v /= T
        else:
            v = q[tbl, s, a]
        if v > best + 1e-12:
            best = v
            choice = a
            count = 1
        elif random_ties and abs(v - best) <= 1e-12:
            count += 1
            if np.random.randint(count) == 0:
                choice = a
    return choice


@numba.njit(cache=True, nogil=True)
def _train_kernel_world(blocked, danger, exits, starts, mv_geom, mv_path, mv_plen,
                        mv_cands, rparams, iparams, q, sharing, alpha, alpha_decay, gamma,
                        eps0, eps_decay, ep0, n_episodes, max_steps, seed, out_time, out_deaths,
                        out_reward, out_exit, visits):
    """Q-learning trials stepping the world with the env's own :func:`step_world` (and
    :func:`encode_state`, :func:`reset_threats`, :func:`_argmax_row`) one call at a
    time: the plain statement of the learner, kept (``kernel="world"``) as what the
    faster kernels are tested against (``tests/evacuation/test_tabular_kernels.py``)."""
    np.random.seed(seed)
    ny, nx = blocked.shape
    n = starts.shape[0]
    K = mv_geom.shape[0]
    pos = starts.copy()
    active = np.ones(n, dtype=np.bool_)
    mv_pos = np.zeros((K, 2), dtype=np.int64)
    mv_phase = np.zeros(K, dtype=np.int64)
    picks = np.zeros(K, dtype=np.int64)
    dirs = np.zeros(K, dtype=np.int64)
    actions = np.zeros(n, dtype=np.int64)
    states = np.zeros(n, dtype=np.int64)
    rew = np.zeros(n)
    event = np.zeros(n, dtype=np.int64)
    old = np.zeros((K, 2), dtype=np.int64)
    was_active = np.zeros(n, dtype=np.bool_)
    on_death_end = iparams[0] == 0
    for ep in range(n_episodes):
        eps = eps0 * eps_decay ** (ep0 + ep)
        a_ep = alpha * alpha_decay ** (ep0 + ep)  # alpha itself when alpha_decay = 1
        for i in range(n):
            pos[i, 0] = starts[i, 0]
            pos[i, 1] = starts[i, 1]
            active[i] = True
            visits[pos[i, 1], pos[i, 0]] += 1
        for k in range(K):
            picks[k] = np.random.randint(mv_cands.shape[0])
        reset_threats(mv_geom, mv_path, mv_cands, mv_pos, mv_phase, picks)
        for t in range(max_steps):
            n_active = 0
            for i in range(n):
                if active[i]:
                    n_active += 1
                    s = encode_state(iparams, nx, ny, pos[i, 0], pos[i, 1], mv_pos, mv_geom)
                    states[i] = s
                    tbl = 0 if sharing == 1 else i
                    if np.random.random() < eps:
                        actions[i] = np.random.randint(8)
                    else:
                        actions[i] = _argmax_row(q, sharing, tbl, s, True)
            if n_active == 0:
                break
            for k in range(K):
                dirs[k] = np.random.randint(8)
            for i in range(n):
                was_active[i] = active[i]
            step_world(blocked, danger, exits, starts, mv_geom, mv_path, mv_plen, rparams,
                       iparams, pos, active, mv_pos, mv_phase, actions, dirs, rew, event, old)
            for i in range(n):
                if not was_active[i]:
                    continue
                out_time[ep, i] += 1
                out_reward[ep, i] += rew[i]
                terminal = event[i] == 2 or (event[i] == 1 and on_death_end)
                if event[i] == 1:
                    out_deaths[ep, i] += 1
                if event[i] == 2:
                    out_exit[ep, i] = True
                s2 = encode_state(iparams, nx, ny, pos[i, 0], pos[i, 1], mv_pos, mv_geom)
                u = 0 if sharing == 1 else i
                s = states[i]
                a = actions[i]
                target = rew[i]
                if not terminal:
                    if sharing == 3:
                        m = -1e300
                        for b in range(q.shape[2]):
                            v = 0.0
                            for tt in range(q.shape[0]):
                                v += q[tt, s2, b]
                            v /= q.shape[0]
                            if v > m:
                                m = v
                    else:
                        m = q[u, s2, 0]
                        for b in range(1, q.shape[2]):
                            if q[u, s2, b] > m:
                                m = q[u, s2, b]
                    target += gamma * m
                q[u, s, a] += a_ep * (target - q[u, s, a])
                if terminal:
                    active[i] = False
                visits[pos[i, 1], pos[i, 0]] += 1


@numba.njit(cache=True)
def _moving_tables(blocked, mv_geom, move_x, move_y, fits):
    """The world's array-taking functions outside the hot loop, as tables over cells: the
    cell reached by each action (:func:`~mjrescue.models.evacuation.grid.try_move`:
    ``move_x[y, x, a]``, ``move_y[y, x, a]``) and whether threat ``k`` fits with its
    lower-left corner on ``(x, y)`` (:func:`~mjrescue.models.evacuation.grid.rect_fits`:
    ``fits[k, y, x]``; outside the grid it never fits)."""
    ny, nx = blocked.shape
    for y in range(ny):
        for x in range(nx):
            for a in range(8):
                x2, y2 = try_move(blocked, x, y, a)
                move_x[y, x, a] = x2
                move_y[y, x, a] = y2
            for k in range(mv_geom.shape[0]):
                fits[k, y, x] = rect_fits(blocked, x, y, mv_geom[k, 0], mv_geom[k, 1])


# The moving-threat kernel's parts (_train_kernel), each one rule of the world or the
# learner written out, inlined into the kernel at numba's IR level (``inline="always"``,
# numba's documentation, "Notes on Inlining"). Those in the loop take one or a few
# arrays: each costs a reference count per call, so the hottest rules stay in the loop.


@numba.njit(inline="always")
def _mk_state(iparams, nx, ny, x, y, mv_pos, mv_geom, K, R, width, nb, distance):
    """:func:`encode_state` written out: the cell, the study's two distances, or the
    target offset and the nearest moving threat's offset bucket."""
    if not distance:
        return y * nx + x
    if iparams[1] == 2:  # the study's two distances
        return encode_state(iparams, nx, ny, x, y, mv_pos, mv_geom)
    i_target = (iparams[3] - x + nx - 1) * (2 * ny - 1) + (iparams[4] - y + ny - 1)
    bucket = nb - 1
    best_d = 1 << 30
    for k in range(K):
        ox, oy = rect_offset(x, y, mv_pos[k, 0], mv_pos[k, 1], mv_geom[k, 0], mv_geom[k, 1])
        d = max(abs(ox), abs(oy))
        if d <= R and d < best_d:
            best_d = d
            bucket = (ox + R) * width + (oy + R)
    return i_target * nb + bucket


@numba.njit(inline="always")
def _mk_choose(q, sharing, T, A, tbl, s, eps):
    """Epsilon-greedy: a random action with probability ``eps``, else
    ``_argmax_row(q, sharing, tbl, s, True)`` written out (the same draws)."""
    if np.random.random() < eps:
        return np.random.randint(8)
    best = -1e300
    count = 0
    choice = 0
    for a in range(A):
        if sharing >= 2:
            v = 0.0
            for tt in range(T):
                v += q[tt, s, a]
            v /= T
        else:
            v = q[tbl, s, a]
        if v > best + 1e-12:
            best = v
            choice = a
            count = 1
        elif abs(v - best) <= 1e-12:
            count += 1
            if np.random.randint(count) == 0:
                choice = a
    return choice


@numba.njit(inline="always")
def _mk_reset(starts, pos, active, visits, mv_geom, mv_path, mv_cands, mv_pos, mv_phase,
              n, K):
    """An episode's start: the agents on their start cells (a visit each), then one pick
    per threat and :func:`reset_threats` written out."""
    for i in range(n):
        pos[i, 0] = starts[i, 0]
        pos[i, 1] = starts[i, 1]
        active[i] = True
        visits[pos[i, 1], pos[i, 0]] += 1
    for k in range(K):
        pick = np.random.randint(mv_cands.shape[0])
        mv_phase[k] = 0
        if mv_geom[k, 3] == 1:
            mv_pos[k, 0] = mv_path[k, 0, 0]
            mv_pos[k, 1] = mv_path[k, 0, 1]
        else:
            mv_pos[k, 0] = mv_cands[pick, 0]
            mv_pos[k, 1] = mv_cands[pick, 1]


@numba.njit(inline="always")
def _mk_hit(danger, x, y, old, mv_pos, mv_geom, K):
    """``_hit(danger, x, y, old, mv_geom) or _hit(danger, x, y, mv_pos, mv_geom)``:
    static danger, or a moving threat's area before or after its move."""
    if danger[y, x]:
        return True
    for k in range(K):
        if in_rect(x, y, old[k, 0], old[k, 1], mv_geom[k, 0], mv_geom[k, 1], mv_geom[k, 2]):
            return True
    for k in range(K):
        if in_rect(x, y, mv_pos[k, 0], mv_pos[k, 1], mv_geom[k, 0], mv_geom[k, 1],
                   mv_geom[k, 2]):
            return True
    return False


@numba.njit(inline="always")
def _mk_learn(q, sharing, T, A, u, s, a, s2, r, terminal, gamma, a_ep):
    """The Q-learning update of :func:`_train_kernel_world`: bootstrap from the best
    value of ``s2`` (the summary table's with ``sharing == 3``) unless terminal."""
    target = r
    if not terminal:
        if sharing == 3:
            m = -1e300
            for b in range(A):
                v = 0.0
                for tt in range(T):
                    v += q[tt, s2, b]
                v /= T
                if v > m:
                    m = v
        else:
            m = q[u, s2, 0]
            for b in range(1, A):
                if q[u, s2, b] > m:
                    m = q[u, s2, b]
        target += gamma * m
    q[u, s, a] += a_ep * (target - q[u, s, a])


@numba.njit(cache=True, nogil=True)
def _train_kernel(blocked, danger, exits, starts, mv_geom, mv_path, mv_plen, mv_cands,
                  rparams, iparams, q, sharing, alpha, alpha_decay, gamma, eps0, eps_decay, ep0,
                  n_episodes, max_steps, seed, out_time, out_deaths, out_reward, out_exit,
                  visits):
    """Q-learning trials in any room (the kernel of rooms with moving threats): what
    :func:`_train_kernel_world` computes, with :func:`step_world`,
    :func:`encode_state`, :func:`reset_threats` and :func:`_argmax_row` written out
    (the same statements in the same order, so the same random draws and floating
    point operations: the same results bit for bit), in this loop and in the ``_mk_*``
    parts numba inlines into it, and ``try_move`` / ``rect_fits`` read from
    :func:`_moving_tables`. An agent's state is encoded once per move, after it (the
    next move's state is that one: nothing moves in between). The state encoding and
    the threats' move stay written out here: as inlined parts they made the loop about
    twice as slow (measured on study 2's room and the complex room: an inlined part's
    array arguments still cost reference counts, once per call). A change to the world's
    rules in :mod:`mjrescue.envs.evacuation.grid` must be made here too:
    ``tests/evacuation/test_tabular_kernels.py::test_moving_threat_kernel_equals_world_kernel_bit_for_bit``
    (this kernel against :func:`_train_kernel_world`, which calls the grid's functions)
    fails otherwise, and
    ``tests/evacuation/test_tabular_kernels.py::test_moving_threat_kernel_equals_recorded_values_bit_for_bit``
    checks both kernels against values recorded before the rules were written out here."""
    np.random.seed(seed)
    ny, nx = blocked.shape
    n = starts.shape[0]
    K = mv_geom.shape[0]
    T = q.shape[0]
    A = q.shape[2]
    move_x = np.zeros((ny, nx, 8), dtype=np.int64)
    move_y = np.zeros((ny, nx, 8), dtype=np.int64)
    fits = np.zeros((K, ny, nx), dtype=np.bool_)
    _moving_tables(blocked, mv_geom, move_x, move_y, fits)
    pos = starts.copy()
    active = np.ones(n, dtype=np.bool_)
    mv_pos = np.zeros((K, 2), dtype=np.int64)
    mv_phase = np.zeros(K, dtype=np.int64)
    dirs = np.zeros(K, dtype=np.int64)
    actions = np.zeros(n, dtype=np.int64)
    states = np.zeros(n, dtype=np.int64)
    old = np.zeros((K, 2), dtype=np.int64)
    on_death_end = iparams[0] == 0
    restart = iparams[0] == 1
    distance = iparams[1] != 0
    R = iparams[2]
    width = 2 * R + 1
    nb = width * width + 1
    for ep in range(n_episodes):
        eps = eps0 * eps_decay ** (ep0 + ep)
        a_ep = alpha * alpha_decay ** (ep0 + ep)  # alpha itself when alpha_decay = 1
        _mk_reset(starts, pos, active, visits, mv_geom, mv_path, mv_cands, mv_pos, mv_phase,
                  n, K)
        for i in range(n):
            states[i] = _mk_state(iparams, nx, ny, pos[i, 0], pos[i, 1], mv_pos, mv_geom, K,
                                  R, width, nb, distance)
        for t in range(max_steps):
            n_active = 0
            for i in range(n):
                if active[i]:
                    n_active += 1
                    tbl = 0 if sharing == 1 else i
                    actions[i] = _mk_choose(q, sharing, T, A, tbl, states[i], eps)
            if n_active == 0:
                break
            for k in range(K):
                dirs[k] = np.random.randint(8)
            # step_world (mjrescue.envs.evacuation.grid) written out: active agents move,
            # then the threats, then each moved agent is checked (and, here in the same
            # pass, learns); held equal by the tests named in the docstring
            for i in range(n):
                if active[i]:
                    x = pos[i, 0]
                    y = pos[i, 1]
                    a = actions[i]
                    pos[i, 0] = move_x[y, x, a]
                    pos[i, 1] = move_y[y, x, a]
            for k in range(K):
                old[k, 0] = mv_pos[k, 0]
                old[k, 1] = mv_pos[k, 1]
            for k in range(K):
                if mv_geom[k, 3] == 1:
                    mv_phase[k] = (mv_phase[k] + 1) % mv_plen[k]
                    mv_pos[k, 0] = mv_path[k, mv_phase[k], 0]
                    mv_pos[k, 1] = mv_path[k, mv_phase[k], 1]
                else:
                    d = dirs[k]
                    nxp = mv_pos[k, 0] + DX[d]
                    nyp = mv_pos[k, 1] + DY[d]
                    if 0 <= nxp < nx and 0 <= nyp < ny and fits[k, nyp, nxp]:
                        mv_pos[k, 0] = nxp
                        mv_pos[k, 1] = nyp
            for i in range(n):
                if not active[i]:
                    continue
                x = pos[i, 0]
                y = pos[i, 1]
                r = rparams[0]
                ev = 0
                if _mk_hit(danger, x, y, old, mv_pos, mv_geom, K):
                    r += rparams[1]
                    ev = 1
                    if restart:
                        pos[i, 0] = starts[i, 0]
                        pos[i, 1] = starts[i, 1]
                        x = pos[i, 0]
                        y = pos[i, 1]
                elif exits[y, x]:
                    r += rparams[2]
                    ev = 2
                # the learner's part, as in _train_kernel_world
                out_time[ep, i] += 1
                out_reward[ep, i] += r
                terminal = ev == 2 or (ev == 1 and on_death_end)
                if ev == 1:
                    out_deaths[ep, i] += 1
                if ev == 2:
                    out_exit[ep, i] = True
                # s2 = encode_state(iparams, nx, ny, x, y, mv_pos, mv_geom), see _mk_state
                if not distance:
                    s2 = y * nx + x
                elif iparams[1] == 2:
                    s2 = encode_state(iparams, nx, ny, x, y, mv_pos, mv_geom)
                else:
                    i_target = (iparams[3] - x + nx - 1) * (2 * ny - 1) + (
                        iparams[4] - y + ny - 1)
                    bucket = nb - 1
                    best_d = 1 << 30
                    for k in range(K):
                        ox, oy = rect_offset(x, y, mv_pos[k, 0], mv_pos[k, 1],
                                             mv_geom[k, 0], mv_geom[k, 1])
                        d = max(abs(ox), abs(oy))
                        if d <= R and d < best_d:
                            best_d = d
                            bucket = (ox + R) * width + (oy + R)
                    s2 = i_target * nb + bucket
                u = 0 if sharing == 1 else i
                _mk_learn(q, sharing, T, A, u, states[i], actions[i], s2, r, terminal, gamma,
                          a_ep)
                states[i] = s2
                if terminal:
                    active[i] = False
                visits[y, x] += 1


@numba.njit(cache=True)
def _static_tables(blocked, danger, exits, iparams, mv_pos, mv_geom, trans, cell_state,
                   cell_event):
    """The world of a task without moving threats as lookup tables over cells
    ``c = y * nx + x``: ``trans[c, a]`` the cell reached by action ``a``
    (:func:`~mjrescue.models.evacuation.grid.try_move`), ``cell_state[c]`` the state index
    (:func:`~mjrescue.envs.evacuation.grid.encode_state`) and ``cell_event[c]`` the
    event of stepping onto ``c`` (1 danger, 2 exit, 0 none: :func:`step_world`'s
    checks with no moving threat, repeated here;
    ``tests/evacuation/test_tabular_kernels.py::test_static_kernel_equals_reference_bit_for_bit``
    holds the kernel that reads these tables equal to the one that calls
    :func:`step_world`)."""
    ny, nx = blocked.shape
    for y in range(ny):
        for x in range(nx):
            c = y * nx + x
            for a in range(8):
                x2, y2 = try_move(blocked, x, y, a)
                trans[c, a] = y2 * nx + x2
            cell_state[c] = encode_state(iparams, nx, ny, x, y, mv_pos, mv_geom)
            if danger[y, x]:
                cell_event[c] = 1
            elif exits[y, x]:
                cell_event[c] = 2
            else:
                cell_event[c] = 0


@numba.njit(cache=True, nogil=True)
def _train_kernel_static(trans, cell_state, cell_event, rew_event, start_cell, on_death_end,
                         q, sharing, alpha, alpha_decay, gamma, eps0, eps_decay, ep0,
                         n_episodes,
                         max_steps, seed, out_time, out_deaths, out_reward, out_exit, visits):
    """:func:`_train_kernel` for a task without moving threats (Table 2's rooms): the
    same learning rule, the same random draws in the same order and the same floating
    point operations, with the world read from the tables of :func:`_static_tables`
    (``visits`` flat over cells). Every array is used in place here, with no call that
    takes one, so no reference counting runs in the loop (each call of
    :func:`step_world` with its 18 arrays cost ~36 atomic reference-count updates).
    It repeats :func:`_train_kernel_world`'s learner (and :func:`_argmax_row`, inlined)
    statement for statement:
    ``tests/evacuation/test_tabular_kernels.py::test_static_kernel_equals_reference_bit_for_bit``
    holds the three kernels equal bit for bit, and
    ``test_static_kernel_continues_a_learner_like_the_reference`` a continued learner."""
    np.random.seed(seed)
    n = start_cell.shape[0]
    T = q.shape[0]
    A = q.shape[2]
    cell = np.zeros(n, dtype=np.int64)
    active = np.ones(n, dtype=np.bool_)
    actions = np.zeros(n, dtype=np.int64)
    states = np.zeros(n, dtype=np.int64)
    for ep in range(n_episodes):
        eps = eps0 * eps_decay ** (ep0 + ep)
        a_ep = alpha * alpha_decay ** (ep0 + ep)  # alpha itself when alpha_decay = 1
        for i in range(n):
            cell[i] = start_cell[i]
            active[i] = True
            visits[cell[i]] += 1
        for t in range(max_steps):
            n_active = 0
            for i in range(n):
                if active[i]:
                    n_active += 1
                    s = cell_state[cell[i]]
                    states[i] = s
                    tbl = 0 if sharing == 1 else i
                    if np.random.random() < eps:
                        actions[i] = np.random.randint(8)
                    else:  # _argmax_row(q, sharing, tbl, s, True), inlined
                        best = -1e300
                        count = 0
                        choice = 0
                        for a in range(A):
                            if sharing >= 2:
                                v = 0.0
                                for tt in range(T):
                                    v += q[tt, s, a]
                                v /= T
                            else:
                                v = q[tbl, s, a]
                            if v > best + 1e-12:
                                best = v
                                choice = a
                                count = 1
                            elif abs(v - best) <= 1e-12:
                                count += 1
                                if np.random.randint(count) == 0:
                                    choice = a
                        actions[i] = choice
            if n_active == 0:
                break
            for i in range(n):
                if not active[i]:
                    continue
                c2 = trans[cell[i], actions[i]]
                ev = cell_event[c2]
                r = rew_event[ev]
                if ev == 1 and not on_death_end:
                    c2 = start_cell[i]  # the restart rule: back to the start
                cell[i] = c2
                out_time[ep, i] += 1
                out_reward[ep, i] += r
                terminal = ev == 2 or (ev == 1 and on_death_end)
                if ev == 1:
                    out_deaths[ep, i] += 1
                if ev == 2:
                    out_exit[ep, i] = True
                s2 = cell_state[c2]
                u = 0 if sharing == 1 else i
                s = states[i]
                a = actions[i]
                target = r
                if not terminal:
                    if sharing == 3:
                        m = -1e300
                        for b in range(A):
                            v = 0.0
                            for tt in range(T):
                                v += q[tt, s2, b]
                            v /= T
                            if v > m:
                                m = v
                    else:
                        m = q[u, s2, 0]
                        for b in range(1, A):
                            if q[u, s2, b] > m:
                                m = q[u, s2, b]
                    target += gamma * m
                q[u, s, a] += a_ep * (target - q[u, s, a])
                if terminal:
                    active[i] = False
                visits[c2] += 1


@numba.njit(cache=True)
def _greedy_kernel(blocked, danger, exits, starts, mv_geom, mv_path, mv_plen, mv_cands,
                   rparams, iparams, q, sharing, agent, max_steps, seed, path_out):
    np.random.seed(seed)
    ny, nx = blocked.shape
    K = mv_geom.shape[0]
    pos = starts[agent: agent + 1].copy()
    one_start = starts[agent: agent + 1].copy()
    active = np.ones(1, dtype=np.bool_)
    mv_pos = np.zeros((K, 2), dtype=np.int64)
    mv_phase = np.zeros(K, dtype=np.int64)
    picks = np.zeros(K, dtype=np.int64)
    for k in range(K):
        picks[k] = np.random.randint(mv_cands.shape[0])
    reset_threats(mv_geom, mv_path, mv_cands, mv_pos, mv_phase, picks)
    dirs = np.zeros(K, dtype=np.int64)
    actions = np.zeros(1, dtype=np.int64)
    rew = np.zeros(1)
    event = np.zeros(1, dtype=np.int64)
    old = np.zeros((K, 2), dtype=np.int64)
    tbl = 0 if sharing == 1 else agent
    path_out[0, 0] = pos[0, 0]
    path_out[0, 1] = pos[0, 1]
    deaths = 0
    total = 0.0
    for t in range(max_steps):
        s = encode_state(iparams, nx, ny, pos[0, 0], pos[0, 1], mv_pos, mv_geom)
        actions[0] = _argmax_row(q, sharing, tbl, s, True)
        for k in range(K):
            dirs[k] = np.random.randint(8)
        step_world(blocked, danger, exits, one_start, mv_geom, mv_path, mv_plen, rparams,
                   iparams, pos, active, mv_pos, mv_phase, actions, dirs, rew, event, old)
        total += rew[0]
        path_out[t + 1, 0] = pos[0, 0]
        path_out[t + 1, 1] = pos[0, 1]
        if event[0] == 1:
            deaths += 1
            if iparams[0] == 0:
                return t + 1, False, deaths, total
        if event[0] == 2:
            return t + 1, True, deaths, total
    return max_steps, False, deaths, total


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
