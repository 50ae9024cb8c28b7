"""The compiled single step's entry kernels (the single env's engine, :mod:`.single`).

The operations of :mod:`.kernels` (:func:`~.kernels.controls_kernel`,
:func:`~.kernels.post_physics_kernel`) in calls of few arguments: the arrays that stay
for an episode reach them as one table of addresses (:func:`array_table`, its entries
named by :data:`TABLE`; a compiled call pays per argument, about 0.05 us an array),
and the env calls them through their compiled entries
(:func:`mjrescue.envs.calls.compiled_entry`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ...calls import _f64_at, _i32_at, address_table, update_table
from ...calls import bools as _bools
from ...calls import f64s as _f64s
from ...calls import i32s as _i32s
from ...calls import i32s_strided as _i32s_strided
from ...calls import i64s as _i64s
from ..task import B_F_CONTROL, B_KEEPS, B_TOTAL
from .kernels import _clip1, _f32_2d, _f64_2d, _f64_3d, _post_core, algorithm2

#: positions in the single env's array table (:data:`TABLE`, :func:`array_table`)
(TAB_QPOS, TAB_QVEL, TAB_XPOS, TAB_GEOM_XPOS, TAB_GEOM_XMAT, TAB_WARNINGS, TAB_EP,
 TAB_WARNING_COUNTS, TAB_INTS, TAB_FLOATS, TAB_DIST4, TAB_GID4, TAB_POW4, TAB_ROWS, TAB_CF,
 TAB_CI, TAB_CTRL, TAB_SCRATCH, TAB_ACTIVE) = range(19)


@numba.njit(cache=True, inline="always")
def _address(tab, k):
    # the address of table entry k (its (address, size, step) triple's first)
    return tab[3 * k]


@numba.njit(cache=True, inline="always")
def _size(tab, k):
    # the item count of table entry k
    return tab[3 * k + 1]


# Views of a contiguous array's memory in another shape: what ``a.reshape(shape)``
# gives, without numba's reshape helper (a call of some 20 ns, against none: the
# post-physics step takes some twenty such views). They hold no reference count: the
# array viewed outlives them (an argument of the kernel that takes them).


@numba.njit(cache=True)
def step_controls_kernel(ax, ay, agent, prev, blk, tab):
    """:func:`controls_kernel` in one call of six arguments for the single env's
    step (a compiled call pays per argument, about 0.05 us an array, over half a
    microsecond for controls_kernel's eleven): the same operations, in the same
    order, on scalars instead of the ``f_rl`` and ``u`` buffers. The arrays
    fixed for an episode, ``cf``, ``ci``, ``ctrl`` and the env's ``active``, come as
    the episode's :func:`array_table` ``tab``.

    ``cf`` float64: the box ``lo``, ``hi`` (4), then ``f_rl (n, 2)``, the residual
    forces, as :func:`controls_kernel` takes them; ``ci`` int64: ``check`` (raw
    continuous actions: finite check and box clip), ``residual``, then
    ``agent_ctrl (n, 2)``. With ``agent >= 0`` robot ``agent`` acts ``(ax, ay)``
    (the action's two numbers as floats: a float32 action widened exactly, as
    ``np.float64`` of its elements) and every other robot the zero action, ``f_rl``
    unread: what the Gymnasium view's step hands the env. ``prev[B_TOTAL]`` is F_bb;
    writes F_control into ``blk[B_F_CONTROL]`` and the motor commands into ``ctrl``. Returns
    the first robot with a non-finite action (nothing written), else -1.
    """
    return _controls_core(ax, ay, agent, prev, blk, tab)


@numba.njit(cache=True)
def step_controls_action_kernel(action, agent, prev, blk, tab):
    """:func:`step_controls_kernel` for robot ``agent`` acting ``action``, a 1-d float32
    or float64 array of any strides (compiled for each of the two, layout ``A``),
    read here: the Gymnasium view's step hands the action itself, without making
    Python floats of it. ``action[0]`` and ``action[1]`` are widened to float64
    exactly, as ``np.float64`` of the elements (what ``tolist`` gives). Returns -2,
    having written nothing, where the action does not hold two numbers; else as
    :func:`step_controls_kernel`."""
    if action.shape[0] != 2:
        return -2
    return _controls_core(np.float64(action[0]), np.float64(action[1]), agent, prev, blk, tab)


@numba.njit(cache=True, inline="always")
def _controls_core(ax, ay, agent, prev, blk, tab):
    # step_controls_kernel's body (see its doc)
    cf, ci = _f64s(tab, TAB_CF), _i64s(tab, TAB_CI)
    ctrl, active = _f64s(tab, TAB_CTRL), _bools(tab, TAB_ACTIVE)
    n = active.shape[0]
    check, residual = ci[0] != 0, ci[1] != 0
    if check:
        for i in range(n):
            if active[i]:
                for c in range(2):
                    x = ((ax if c == 0 else ay) if i == agent else 0.0) if agent >= 0 \
                        else cf[4 + 2 * i + c]
                    if not math.isfinite(x):
                        return i
    for i in range(n):
        if agent >= 0:
            fx = ax if i == agent else 0.0
            fy = ay if i == agent else 0.0
        else:
            fx, fy = cf[4 + 2 * i], cf[5 + 2 * i]
        if check:
            fx = min(max(fx, cf[0]), cf[2])
            fy = min(max(fy, cf[1]), cf[3])
        if not active[i]:
            ux, uy = 0.0, 0.0
        else:
            ux, uy = algorithm2(prev[B_TOTAL, i, 0], prev[B_TOTAL, i, 1], fx, fy, residual)
        blk[B_F_CONTROL, i, 0] = ux
        blk[B_F_CONTROL, i, 1] = uy
        if active[i]:
            ctrl[ci[2 + 2 * i]] = _clip1(ux)
            ctrl[ci[3 + 2 * i]] = _clip1(uy)
        else:
            ctrl[ci[2 + 2 * i]] = 0.0
            ctrl[ci[3 + 2 * i]] = 0.0
    return -1


@numba.njit(cache=True)
def step_post_kernel(tab, steps, check, blk, obs):
    return _step_post(tab, steps, check, blk, obs, -1, True)


@numba.njit(cache=True)
def reset_post_kernel(tab, blk, obs):
    """The sensing, behaviour vectors and observations of a reset's state
    (FormationParallelEnv's ``_sense`` and ``_observe`` of every robot) through the
    step's table: :func:`step_post_kernel` without the physics check and the
    evaluation. Writes the sensor's buffers, ``blk`` 0-5 and 9 (behaviours, slots,
    formation flags) and ``obs (n, D)`` (``D`` the length of the observation's layout,
    :func:`~mjrescue.envs.formation.task.observation_size`); leaves ``ep`` and the
    step's rows alone."""
    _step_post(tab, 0, False, blk, obs, -1, False)


@numba.njit(cache=True)
def step_post_agent_kernel(tab, steps, check, blk, obs, agent):
    """:func:`step_post_kernel` for the one-robot step of the Gymnasium view: only
    robot ``agent``'s observation is made, into ``obs (D,)`` (float32)."""
    return _step_post(tab, steps, check, blk, _f32_2d(obs, 1, obs.shape[0]), agent, True)


@numba.njit(cache=True)
def _step_post(tab, steps, check, blk, obs, agent, evaluate):
    """:func:`post_physics_kernel` for the single env's step, in five arguments (see
    :func:`step_controls_kernel`): the arrays fixed for an episode come as its
    :func:`array_table` ``tab``; ``ints`` is :func:`pack_static`'s (its header of
    :data:`~.kernels.INTS_HEADER` entries, the observation's goal-distance flag last)
    followed by the physics check's warning ids and their count, ``floats`` :func:`pack_static`'s
    followed by the 11 behaviour gains of :func:`_params`; the ray origins, the
    positions and the active robots' formation displacements are the table's scratch
    array (``6 n`` floats), so the step allocates nothing, and the formation flags
    (``keeps``) go into ``blk[B_KEEPS, :, 0]`` (1.0 or 0.0) of the step's block
    ``blk (len(BLOCK), n, 2)`` (:data:`mjrescue.envs.formation.task.BLOCK`)."""
    active = _bools(tab, TAB_ACTIVE)
    n = active.shape[0]
    qpos, qvel = _f64s(tab, TAB_QPOS), _f64s(tab, TAB_QVEL)
    xpos = _f64_2d(_f64s(tab, TAB_XPOS), _size(tab, TAB_XPOS) // 3, 3)
    geom_xpos = _f64_2d(_f64s(tab, TAB_GEOM_XPOS), _size(tab, TAB_GEOM_XPOS) // 3, 3)
    geom_xmat = _f64_2d(_f64s(tab, TAB_GEOM_XMAT), _size(tab, TAB_GEOM_XMAT) // 9, 9)
    warnings, ep = _i32s_strided(tab, TAB_WARNINGS), _f64s(tab, TAB_EP)
    warning_counts = _i32s(tab, TAB_WARNING_COUNTS)
    ints, floats = _i32s(tab, TAB_INTS), _f64s(tab, TAB_FLOATS)
    R = _size(tab, TAB_DIST4) // (2 * n)
    if _size(tab, TAB_DIST4) != 2 * n * R or _size(tab, TAB_GID4) != 2 * n * R or \
            _size(tab, TAB_POW4) != 2 * n * R:
        raise ValueError("the sensor's buffers must hold (1, n, R, 2) items")
    dist4 = numba.carray(_f64_at(_address(tab, TAB_DIST4)), (1, n, R, 2))
    gid4 = numba.carray(_i32_at(_address(tab, TAB_GID4)), (1, n, R, 2))
    pow4 = numba.carray(_f64_at(_address(tab, TAB_POW4)), (1, n, R, 2))
    terms = _f64_2d(_f64s(tab, TAB_ROWS), n, _size(tab, TAB_ROWS) // n)
    nw = np.int64(ints[ints.shape[0] - 1])
    wids = ints[ints.shape[0] - 1 - nw:ints.shape[0] - 1]
    prm = floats[floats.shape[0] - 11:]
    scr = _f64s(tab, TAB_SCRATCH)
    pnt = _f64_3d(scr[0:3 * n], 1, n, 3)
    pos = _f64_2d(scr[3 * n:5 * n], n, 2)
    fd_act = scr[5 * n:6 * n]
    group, last, code = _post_core(
        qpos, xpos, geom_xpos, geom_xmat, active, ep, steps, ints, floats, prm, dist4, gid4,
        pow4, pnt, check, warnings, wids, warning_counts, qvel, blk, blk[B_KEEPS, :, 0], terms,
        obs,
        pos, fd_act, agent, evaluate)
    if code == 0:
        for i in range(n):
            blk[B_KEEPS, i, 1] = 0.0
    return group, last, code


# ------------------------------------------------ the single env's array table
#: An :func:`array_table`'s arrays, by name and dtype, in its order: ``data``'s qpos,
#: qvel, xpos, geom_xpos, geom_xmat, warning numbers; the episode's ``_ep`` and warning
#: counts; ``ints``, ``floats``; the sensor's dist4, gid4, pow4; the step's rows (of
#: :data:`~mjrescue.envs.formation.task.STEP_TERMS`); the controls' ``cf``, ``ci`` and
#: ``data.ctrl``; the post-physics step's scratch (``6 n`` floats); the env's ``active``.
TABLE = (("qpos", np.float64), ("qvel", np.float64), ("xpos", np.float64),
         ("geom_xpos", np.float64), ("geom_xmat", np.float64), ("warnings", np.int32),
         ("ep", np.float64), ("warning_counts", np.int32), ("ints", np.int32),
         ("floats", np.float64), ("dist4", np.float64), ("gid4", np.int32),
         ("pow4", np.float64), ("rows", np.float64), ("cf", np.float64), ("ci", np.int64),
         ("ctrl", np.float64), ("scratch", np.float64), ("active", np.bool_))
TABLE_NAMES = tuple(name for name, _ in TABLE)
TABLE_DTYPES = tuple(np.dtype(t) for _, t in TABLE)
_STRIDED = TAB_WARNINGS  # (a field of MuJoCo's struct array)


def array_table(arrays) -> np.ndarray:
    """The arrays a formation env's compiled step reads and writes that stay for an
    episode, as one int64 array of ``(address, size, step)`` triples: one argument
    of :func:`step_post_kernel` and :func:`step_controls_kernel` instead of
    nineteen (each array argument of a compiled call costs about 0.05 us: numba
    wraps it for the call). The kernels view the memory in place (``numba.carray``),
    so they read and write the very arrays given; those views hold no reference
    count, so the kernels' many slices of them count none either (the post-physics
    call took about 6 us with the arrays as arguments, about 3 us with the table,
    on the same state).

    ``arrays`` in the order of :data:`TABLE_DTYPES`, each of its dtype and
    C-contiguous, but the warning numbers (a field of MuJoCo's struct array): one
    dimension, a positive stride that is a multiple of its item; anything else
    raises ``TypeError``. The table holds no reference: whoever calls the kernels with it
    keeps ``arrays`` alive as long (``_FastStep.calls`` holds both), and an array
    replaced (a new episode's ``_ep``) needs its triple rewritten
    (:func:`update_array_table`) or a new table.
    """
    return address_table(arrays, TABLE_DTYPES, strided=(_STRIDED,), name="array_table")


def update_array_table(tab: np.ndarray, arrays, positions) -> None:
    """:func:`array_table`'s triples of ``arrays[k]``, ``k`` in ``positions``, written
    into ``tab`` in place (with its checks): the table of a new episode, whose
    arrays are the last one's but a few (its ``_ep`` and warning counts)."""
    update_table(tab, arrays, TABLE_DTYPES, positions, strided=(_STRIDED,),
                 name="array_table")
