"""The compiled kernels of :mod:`mjrescue.agents.evacuation.tabular` (numba): whole
trials of tabular Q-learning in one loop over episodes and steps, and the greedy
rollout. The three training kernels (``world``, ``reference``, ``static``) and what
they share are described, and chosen, by :func:`mjrescue.agents.evacuation.tabular.train`;
they give the same results bit for bit (``tests/evacuation/test_tabular_kernels.py``).
"""

from __future__ import annotations


import numba
import numpy as np

from mjrescue.envs.evacuation.grid import encode_state, reset_threats, step_world
from mjrescue.models.evacuation.grid import DX, DY, in_rect, rect_fits, rect_offset, try_move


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
