"""The compiled single step of the formation task (an engine over the reference).

:class:`CompiledStep` is a base of
:class:`~mjrescue.envs.formation.env.FormationParallelEnv` before the reference
(:class:`~mjrescue.envs.formation.env.FormationTask`): its ``step`` runs the task
as two numba calls (:mod:`.kernels`) around one ``mj_step`` call where
:func:`~mjrescue.envs.formation.engines.choose` says they cover the env (the study's
unit-center reference with fixed slots, the compiled ray sensor, no subclass
hooks). ``_apply_actions`` and ``_finish_step`` (the base's two halves of a step,
which the batched VecEnv calls around its own physics, and the base's ``step`` for
subclasses) use the same kernels where they can. Malformed actions go through the
base's validation (its errors); after a physics fault (the base's contract,
``FAULT_*``), and where the kernels do not cover the env, the reference's numpy
hooks run. All give the same numbers (``tests/formation/test_formation_engines.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium
import mujoco
import numpy as np

from ...base import _BAD_WARNING_IDS, world_bounds
from ...calls import compiled_entry
from ..task import (B_F_CONTROL, B_INFO_F_BB, B_INFO_F_CONTROL, B_TOTAL, BLOCK,
                    DISCRETE_FORCES, FD_MODES, REWARD, STEP_TERMS, step_info, task_floats)
from . import choose
from .kernels import _params, controls_kernel, pack_static
from .single_kernels import (TAB_ACTIVE, TAB_EP, TAB_WARNING_COUNTS, TABLE_NAMES, array_table,
                             reset_post_kernel, step_controls_action_kernel,
                             step_controls_kernel, step_post_agent_kernel, step_post_kernel,
                             update_array_table)


def engine_reference(cls: type) -> type:
    """The env class whose hooks the engines stand in for: the one that has
    :class:`CompiledStep` as a direct base (``FormationParallelEnv``)."""
    return next(k for k in cls.__mro__ if CompiledStep in k.__bases__)


class CompiledStep:
    """The compiled single step: ``step``, the one-robot step of the Gymnasium view,
    ``_apply_actions``, ``_finish_step`` and a reset's ``_sense`` / ``_observe_all``
    through the kernels where :func:`~mjrescue.envs.formation.engines.choose` allows,
    else the reference's (``super()``)."""

    # ``step`` runs the task code as two numba calls (envs/formation/engines/kernels.py)
    # around one ``mj_step`` call where they cover the case: the study's
    # unit-center reference with fixed slots, the compiled ray sensor, no subclass
    # hooks. ``_apply_actions`` and ``_finish_step`` (the base's two halves of a
    # step, which the batched VecEnv calls around its own physics, and the base's
    # ``step`` for subclasses) use the same kernels where they can. Malformed
    # actions go through the base's validation (its errors); after a physics fault,
    # and for the other references, the numpy hooks below run. All give the same
    # numbers (tests/formation/test_formation_speed.py).
    def _fast(self) -> _FastStep:
        fs = self.__dict__.get("_fast_step")
        if fs is None:
            fs = self._fast_step = _FastStep(self)
        elif fs.seen is not self.sensor:  # another sensor: chosen again
            fs.rechoose(self)
        return fs

    def _sense(self) -> None:
        fs = self._fast()
        if fs.post:
            # the sensing, behaviours and observations in one compiled call on the
            # step's table (reset_post_kernel): the reference's numbers (its _sense and
            # _observe); the observations wait for _observe_all
            if fs.sensor is not self.sensor:
                fs.bind(self)
            calls = fs.calls or fs.resolve(self)
            blk = np.zeros(fs.blk_shape)
            obs = np.empty(fs.obs_shape, np.float32)
            calls.reset(calls.tab, blk, obs)
            self._beh, self._behaviors, self._powers = blk, None, None
            self._sensed_obs = (blk, obs)
            return
        super()._sense()

    def _observe_all(self) -> dict[str, np.ndarray]:
        """The observations the compiled ``_sense`` of this reset made (the numbers of
        ``_observe``, as rows of one array), by agent; else the reference's."""
        sensed = self.__dict__.get("_sensed_obs")
        if sensed is None or sensed[0] is not self._beh:
            return super()._observe_all()
        self._sensed_obs = None
        o, rows = sensed[1], self.agent_id
        return {a: o[rows[a]] for a in self.agents}

    def step(self, actions):
        fs = self._fast()
        if not fs.fused or not self.agents:  # (no live episode: the base's errors)
            return super().step(actions)  # the base's: _apply_actions, physics, _finish_step
        if fs.sensor is not self.sensor:
            fs.bind(self)
        # this step's arrays, one allocation (see _FastStep.blk_shape)
        blk = np.empty(fs.blk_shape)
        # Algorithm 2's inputs: the fast path for well-formed actions (_fill_actions);
        # anything else (and a non-finite action) goes through _set_controls and the
        # base's validation, which raises its error
        prev = self._beh
        if prev is None:
            prev = self._reset_block(fs)
        calls = fs.calls or fs.resolve(self)
        if self.agents and self._fill_actions(actions, fs) and \
                calls.controls(0.0, 0.0, -1, prev, blk, calls.tab) < 0:
            self._f_control = None  # blk[B_F_CONTROL] once the step is done (the property)
        else:
            self._set_controls(actions, fs, self._views())  # validates (base's errors), clips
            blk[B_F_CONTROL] = self.f_control
        out = self._physics_and_task(fs, blk)
        if out is None:  # physics fault: the base's containment
            self._f_control = blk[B_F_CONTROL]
            result = super()._finish_step(self._physics_error_text(self._fault))
        else:
            result = self._step_outputs(fs, blk, fs.rows, *out)
        if self.render_mode == "human":  # (the window of the base's step, see its render)
            self._show()
        return result

    def _step_agent(self, agent: str, action):
        """``step`` with ``agent`` acting ``action`` and every other robot the zero
        action, returning ``agent``'s outputs alone as the Gymnasium view hands them
        on: ``(observation, reward, terminated, truncated, info)``, the values
        ``step`` gives for ``agent`` (float reward, bool flags). The fused step
        without the other robots' dicts. Returns ``None``, having changed nothing,
        where the fused step does not cover the call (subclass hooks, another sensor,
        a robot that left, an action that is not a float array of the box's shape or
        an int in ``[0, 5)``, a non-finite action): the caller then takes ``step``,
        with its validation and errors. :meth:`_agent_stepper` gives the same step as
        a function of the action alone."""
        return self._agent_stepper(agent, _none)(action)

    def _agent_stepper(self, agent: str, fallback):
        """``agent``'s one-robot step (:meth:`_step_agent`) as a function of the action
        alone, which calls ``fallback(action)`` instead where ``_step_agent`` would
        return ``None``. :class:`~mjrescue.envs.single.SingleAgentEnv` takes it as its
        ``step`` when the teammates keep their default zero action: one call from the
        learner to the compiled step, with what stays for the env looked up once."""
        fs = self._fast()
        env = self
        i = self.agent_id[agent]
        n = self.n
        blk_shape, obs_len = fs.blk_shape, fs.obs_shape[1]
        discrete, pairs, shape = fs.discrete, fs.discrete_pairs, fs.shape
        f32, f64 = fs.float_dtypes
        float_dtypes = fs.float_dtypes
        max_steps = fs.max_steps
        row = fs.rows[i]  # (agent's row of the per-step outputs: a view, read by tolist)
        k_fc, k_fbb = (B_INFO_F_CONTROL, i), (B_INFO_F_BB, i)
        empty, float32, ndarray, int64 = np.empty, np.dtype(np.float32), np.ndarray, np.int64
        mj_step, mj_kinematics = mujoco.mj_step, mujoco.mj_kinematics
        base_finish = super()._finish_step

        def step(action):
            s = env.sensor
            if fs.seen is not s:  # another sensor: chosen again
                fs.rechoose(env)
            if not fs.fused or len(env.agents) != n:
                return fallback(action)
            if fs.sensor is not s:  # (bound only to a compiled RaySensor)
                fs.bind(env)
            calls = fs.calls or fs.resolve(env)
            tab = calls.tab
            blk = empty(blk_shape)
            prev = env._beh
            if prev is None:
                prev = env._reset_block(fs)
            if discrete:
                if (type(action) is not int and type(action) is not int64) or \
                        not 0 <= action < 5:
                    return fallback(action)
                ax, ay = pairs[action]
                code = calls.controls(ax, ay, i, prev, blk, tab)
            elif type(action) is ndarray and action.ndim == 1:
                # the array itself to the kernel, which reads its two numbers (and says
                # -2 for another length): the entry for its dtype, else Python floats
                dt = action.dtype
                if dt is f32:
                    code = calls.controls_f32(action, i, prev, blk, tab)
                elif dt is f64:
                    code = calls.controls_f64(action, i, prev, blk, tab)
                elif dt in float_dtypes and action.shape == shape:
                    ax, ay = action.tolist()  # (Python floats: float32 widened exactly)
                    code = calls.controls(ax, ay, i, prev, blk, tab)
                else:
                    return fallback(action)
            else:
                return fallback(action)
            if code != -1:
                return fallback(action)  # (non-finite, or not two numbers: nothing changed)
            post = calls.post_agent
            env._f_control = None  # blk[B_F_CONTROL] once the step is done (the property)
            # _physics_and_task, inline
            mj_step(env.model, env.data, env.frame_skip)  # nstep, positional: faster
            if env.kinematics_after_step:  # sense the new state (see the class doc)
                mj_kinematics(env.model, env.data)
            steps = env.steps = env.steps + 1
            render = env.render_mode
            if render:
                env.trail.append(np.where(env.active[:, None], env.positions(), np.nan))
            obs = empty(obs_len, float32)  # (agent's alone)
            group, last, code = post(tab, steps, True, blk, obs, i)
            if code != 0:  # physics fault: the base's containment
                env._fault = code
                env.steps = steps - 1
                if render:
                    env.trail.pop()
                env._f_control = blk[B_F_CONTROL]
                o, r, te, tr, inf = base_finish(env._physics_error_text(code))
                return o[agent], float(r[agent]), bool(te[agent]), bool(tr[agent]), inf[agent]
            # powers and the behaviours dict are made when read (properties)
            env._beh = blk
            env._behaviors = env._powers = None
            trunc = steps >= max_steps and not group
            t = row.tolist()
            reward = t[REWARD]
            info = step_info(t, blk[k_fbb], blk[k_fc])
            if last:
                info["episode_metrics"] = env._episode_metrics(i, group)
            if group or trunc:
                env._remove_all()
            return obs, reward, group, trunc, info

        return step

    def _reset_block(self, fs: _FastStep) -> np.ndarray:
        """A step block holding the F_bb of the state ``reset`` left (``blk[B_TOTAL]``), read
        by the first step's Algorithm 2."""
        prev = np.zeros(fs.blk_shape)
        prev[B_TOTAL] = self.behaviors["total"]
        return prev

    def _physics_and_task(self, fs: _FastStep, blk: np.ndarray):
        """The fused step after the controls: the physics, then the compiled task step
        (sensing, behaviours, rewards, running sums, observations into ``blk``,
        ``fs.rows`` and a new observation array). Returns ``(obs, group, last)``,
        or ``None`` on a physics fault (its code in ``self._fault``, the step count
        and trail as before the step)."""
        mujoco.mj_step(self.model, self.data, self.frame_skip)  # nstep, positional: faster
        if self.kinematics_after_step:  # sense the new state (see the class doc)
            mujoco.mj_kinematics(self.model, self.data)
        self.steps += 1
        if self.render_mode:
            self.trail.append(np.where(self.active[:, None], self.positions(), np.nan))
        obs = np.empty(fs.obs_shape, np.float32)
        calls = fs.calls or fs.resolve(self)
        group, last, code = calls.post(calls.tab, self.steps, True, blk, obs)
        if code != 0:
            self._fault = code
            self.steps -= 1
            if self.render_mode:
                self.trail.pop()
            return None
        # powers and the behaviours dict are made when read (properties)
        self._beh, self._behaviors, self._powers = blk, None, None
        return obs, group, last

    def _apply_actions(self, actions):
        fs = self._fast()
        if not fs.controls:
            return super()._apply_actions(actions)  # (the reference's _controls)
        u = self._set_controls(actions, fs, self._views())
        self._before_physics()
        return u

    def _fill_actions(self, actions, fs: _FastStep) -> bool:
        """Copy well-formed actions into ``fs.f_rl`` (discrete: the study's forces).

        True when every active agent has one: an int in range (discrete) or a float
        array of the action shape (continuous; finiteness is checked and the box
        clipped by the compiled kernel). False for anything else, which then
        goes through the base's validation and its errors.
        """
        agents = self.agents
        if type(actions) is not dict or len(actions) != len(agents):
            return False
        f, rows = fs.f_rl, self.agent_id
        get = actions.get
        if fs.discrete:
            forces = fs.discrete_rows
            for a in agents:
                x = get(a)
                tx = type(x)
                if (tx is int or tx is np.int64) and 0 <= x < 5:
                    f[rows[a]] = forces[x]
                else:
                    return False
            return True
        shape = fs.shape
        for a in agents:
            x = get(a)
            if type(x) is np.ndarray and x.shape == shape and x.dtype.kind == "f":
                f[rows[a]] = x
            else:
                return False
        return True

    def _set_controls(self, actions, fs: _FastStep, v: tuple) -> np.ndarray:
        """Validate the actions, run Algorithm 2, write ``data.ctrl`` (compiled)."""
        agents = self.agents
        if not agents:
            raise RuntimeError("step() called with no active agents; call reset() first")
        f, aid = fs.f_rl, self.agent_id
        ok = self._fill_actions(actions, fs)
        check = ok and not fs.discrete
        if not ok:  # the base's validation: its errors, its clipping
            for a, act in self.validate_actions(actions).items():
                f[aid[a]] = DISCRETE_FORCES[int(act)] if fs.discrete else act
        u = np.empty((self.n, 2))
        f_control = np.empty((self.n, 2))
        beh = self._beh
        total = beh[B_TOTAL] if beh is not None else self.behaviors["total"]
        bad = controls_kernel(f, check, fs.lo, fs.hi, total, self.active, fs.residual, v.ctrl,
                              fs.agent_ctrl, f_control, u)
        if bad >= 0:
            self.validate_actions(actions)  # raises the base's error for the bad action
            raise ValueError(f"agent {self.possible_agents[bad]!r}: action has NaN or "
                             "infinite values")
        self.f_control = f_control
        return u

    def _finish_step(self, error):
        fs = self._fast()
        if error is not None or not fs.post:
            return super()._finish_step(error)
        if fs.sensor is not self.sensor:
            fs.bind(self)
        self.steps += 1
        if self.render_mode:
            self.trail.append(np.where(self.active[:, None], self.positions(), np.nan))
        blk = np.empty(fs.blk_shape)  # as in step()
        blk[B_F_CONTROL] = self.f_control
        obs = np.empty(fs.obs_shape, np.float32)
        calls = fs.calls or fs.resolve(self)
        group, last, _ = calls.post(calls.tab, self.steps, False, blk, obs)
        self._beh, self._behaviors, self._powers = blk, None, None
        return self._step_outputs(fs, blk, fs.rows, obs, group, last)

    def _step_outputs(self, fs, blk, rows, obs, group, last):
        """The step's dicts from the compiled step's arrays; ends the episode."""
        trunc = self.steps >= fs.max_steps and not group
        rows = rows.tolist()
        aid = self.agent_id
        agents = self.agents
        obs_d, rewards, infos = {}, {}, {}
        for a in agents:
            i = aid[a]
            t = rows[i]
            obs_d[a] = obs[i]
            rewards[a] = t[REWARD]
            info = step_info(t, blk[B_INFO_F_BB, i], blk[B_INFO_F_CONTROL, i])
            if last:
                info["episode_metrics"] = self._episode_metrics(i, group)
            infos[a] = info
        terms = dict.fromkeys(agents, group)
        truncs = dict.fromkeys(agents, trunc)
        if group or trunc:
            self._remove_all()
        return obs_d, rewards, terms, truncs, infos


def _none(action):
    return None


class _Static(NamedTuple):
    """The fixed arguments of :func:`~.kernels.post_physics_kernel` (:func:`pack_static`)."""

    ints: np.ndarray
    floats: np.ndarray


class _Last(NamedTuple):
    """The views, table and arrays :meth:`_FastStep.resolve` last made."""

    views: object  # the env's DataViews
    tab: np.ndarray
    arrays: tuple


class _Calls(NamedTuple):
    """The compiled single step's entries and the episode's array table
    (:meth:`_FastStep.resolve`)."""

    controls: object  # step_controls_kernel
    post: object  # step_post_kernel
    tab: np.ndarray  # the episode's array table (single_kernels.array_table)
    arrays: tuple  # the arrays it holds, in single_kernels.TABLE's order
    post_agent: object  # step_post_agent_kernel
    reset: object  # reset_post_kernel
    controls_f32: object  # step_controls_action_kernel for float32 actions
    controls_f64: object  # and for float64 ones


class _FastStep:
    """What the compiled step needs of one env, gathered once (no views of ``data``:
    a deep copy of the env would turn them into detached arrays)."""

    def __init__(self, env):
        c = env.config
        space = env._act_spaces[env.possible_agents[0]]
        self.rechoose(env)
        self.discrete = bool(c.discrete)
        self.residual = bool(c.residual)
        box_ok = isinstance(space, gymnasium.spaces.Box) and space.shape == (2,)
        self.shape = (2,)
        self.float_dtypes = (np.dtype(np.float32), np.dtype(np.float64))
        self.discrete_rows = [DISCRETE_FORCES[k].copy() for k in range(len(DISCRETE_FORCES))]
        self.discrete_pairs = [tuple(r.tolist()) for r in self.discrete_rows]
        if box_ok:
            self.lo = np.ascontiguousarray(space.low, dtype=np.float64)
            self.hi = np.ascontiguousarray(space.high, dtype=np.float64)
        else:
            self.lo, self.hi = -np.ones(2), np.ones(2)
        # step_controls_kernel's packed arguments: the box and the residual forces
        # f_rl (a view), the check and residual flags and the control indices
        self.cf = np.concatenate([self.lo, self.hi, np.zeros(2 * env.n)])
        self.f_rl = self.cf[4:].reshape(env.n, 2)
        self.agent_ctrl = np.ascontiguousarray(env.index.agent_ctrl, dtype=np.int64)
        self.ci = np.concatenate([[int(not self.discrete), int(self.residual)],
                                  self.agent_ctrl.ravel()]).astype(np.int64)
        # a step's block: the rows of task.BLOCK
        self.blk_shape = (len(BLOCK), env.n, 2)
        self.obs_shape = (env.n, *env._obs_spaces[env.possible_agents[0]].shape)
        # per-step outputs, a row of task.STEP_TERMS a robot, read at once (copied)
        self.rows = np.zeros((env.n, len(STEP_TERMS)))
        self.agent_qpos = np.ascontiguousarray(env.index.agent_qpos, dtype=np.int64)
        self.offsets = np.array(env.offsets, dtype=np.float64)  # (own copy: see _reset_task)
        self.offsets_key = self.offsets.tobytes()
        self.prm = _params(c.bb)
        self.fprm = np.array(task_floats(c, world_bounds(env.scene.arena)), dtype=np.float64)
        self.fd_mode = FD_MODES[c.fd_reduction]
        self.max_steps = int(c.max_steps)
        self.n_obstacles = int(c.n_obstacles)
        self.goal_distance = bool(c.observe_goal_distance)  # (the observation's slot)
        self.pnt = np.zeros((1, env.n, 3))
        self.scratch = np.zeros(6 * env.n)  # step_post_kernel's (see its doc)
        self.sensor = None
        self.static: _Static | None = None  # bind()'s
        self.calls: tuple | None = None  # resolve()'s, for the episode
        self.entries: tuple | None = None  # the kernels' compiled entries (resolve)
        self.last: tuple | None = None  # the views, table and arrays resolve() last made

    def rechoose(self, env) -> None:
        """The engines that cover ``env`` with its sensor now (:func:`.choose`)."""
        self.use = choose(env, engine_reference(type(env)))
        self.seen = env.sensor

    @property
    def controls(self) -> bool:
        return self.use.controls

    @property
    def post(self) -> bool:
        return self.use.post

    @property
    def fused(self) -> bool:
        return self.use.fused

    def __getstate__(self) -> dict:
        # the compiled entries do not pickle, and a copy's arrays are others: the copy
        # resolves its calls again
        return {**self.__dict__, "calls": None, "entries": None, "last": None}

    def __setstate__(self, state: dict) -> None:
        # a copy (deep copy, pickle) copies cf and f_rl apart: f_rl is a view of cf again
        self.__dict__.update(state)
        self.f_rl = self.cf[4:].reshape(-1, 2)
        self.calls = self.entries = self.last = None
        # numpy's own dtype objects again (a copied dtype is equal, not identical: the
        # one-robot step picks its action entry by identity)
        self.float_dtypes = (np.dtype(np.float32), np.dtype(np.float64))

    def resolve(self, env) -> tuple:
        """A :class:`_Calls` (``controls``, ``post``, ``tab``, ``arrays``, ``post_agent``,
        ``reset``, ``controls_f32``, ``controls_f64``): the compiled entries of
        :func:`step_controls_kernel`, :func:`step_post_kernel`,
        :func:`step_post_agent_kernel`, :func:`reset_post_kernel` and
        :func:`step_controls_action_kernel` for 1-d float32 and float64 actions of any
        strides (``entries``) and the episode's :func:`~.single_kernels.array_table`
        ``tab`` of ``arrays``, the arrays the kernels use that stay for the episode
        (the views of ``data``, the episode's ``_ep`` and warning counts, this
        object's packed arrays and the sensor's buffers, the env's ``active``: made
        once, changed in place), held here as long as ``tab``. The step adds its own:
        the action's two floats, the robot (an int), the previous and the new block
        and the new observation array, all of the types the entries were resolved for
        (float64 ``blk_shape``, float32 ``obs_shape``, or one robot's row of it for
        ``post_agent``, C order), and the step count (an int). Made again for each episode
        (``_reset_task``), after ``bind`` and in a copy, so every array it holds is the
        env's now. Where only the episode's arrays are new (the same views of ``data``, the
        same ``active`` and sensor: a reset), the last table is rewritten at their two
        positions alone (:func:`~.single_kernels.update_array_table`)."""
        v = env._views()
        last = self.last
        entries = self.entries
        if entries is not None and last is not None and last.views is v and \
                last.arrays[TAB_ACTIVE] is env.active:
            arrays = list(last.arrays)
            arrays[TAB_EP], arrays[TAB_WARNING_COUNTS] = env._ep, env._warn_counts
            arrays = tuple(arrays)
            tab = last.tab
            update_array_table(tab, arrays, (TAB_EP, TAB_WARNING_COUNTS))
            self.last = _Last(v, tab, arrays)
            self.calls = _Calls(tab=tab, arrays=arrays, **entries)
            return self.calls
        named = {"qpos": v.qpos, "qvel": v.qvel, "xpos": v.xpos, "geom_xpos": v.geom_xpos,
                 "geom_xmat": v.geom_xmat, "warnings": v.warnings, "ep": env._ep,
                 "warning_counts": env._warn_counts, "ints": self.ints, "floats": self.floats,
                 "dist4": self.dist4, "gid4": self.gid4, "pow4": self.pow4, "rows": self.rows,
                 "cf": self.cf, "ci": self.ci, "ctrl": v.ctrl, "scratch": self.scratch,
                 "active": env.active}
        arrays = tuple(named[k] for k in TABLE_NAMES)
        tab = array_table(arrays)
        self.last = _Last(v, tab, arrays)
        if entries is None:  # the types of the arguments: fixed, resolved once (see bind)
            blk = np.zeros(self.blk_shape)
            obs = np.zeros(self.obs_shape, np.float32)
            # an action of any strides (layout A): the entries read the strides
            f32, f64 = (compiled_entry(step_controls_action_kernel,
                                       (np.zeros(4, dt)[::2], 0, blk, blk, tab))
                        for dt in (np.float32, np.float64))
            entries = self.entries = dict(
                controls=compiled_entry(step_controls_kernel, (0.0, 0.0, 0, blk, blk, tab)),
                post=compiled_entry(step_post_kernel, (tab, 0, True, blk, obs)),
                post_agent=compiled_entry(step_post_agent_kernel,
                                          (tab, 0, True, blk, obs[0].copy(), 0)),
                reset=compiled_entry(reset_post_kernel, (tab, blk, obs)),
                controls_f32=f32, controls_f64=f64)
        self.calls = _Calls(tab=tab, arrays=arrays, **entries)
        return self.calls

    def bind(self, env) -> None:
        """The per-env arguments of ``post_physics_kernel`` (the sensor's arrays)."""
        s = self.sensor = env.sensor
        ints, floats = pack_static(self.agent_qpos, s.agent_body, s.directions, s.geoms,
                                   s.chan, s.gtype, s.gsize, s.gbody, s.grbound, s.cutoff,
                                   s.radius, s.sensor_range, self.offsets, self.fprm,
                                   self.max_steps, self.fd_mode, self.n_obstacles, s.sector,
                                   s.boundaries, self.goal_distance)
        self.static = _Static(ints, floats)  # (the batched engines')
        # step_post_kernel's: the warning ids after the ints, the gains after the floats
        wids = np.asarray(_BAD_WARNING_IDS, dtype=np.int32)
        self.ints = np.concatenate([ints, wids, [len(wids)]]).astype(np.int32)
        self.floats = np.concatenate([floats, self.prm])
        self.dist4, self.gid4, self.pow4 = s._dist4, s._gid4, s._pow4
        self.calls = self.entries = self.last = None  # resolved again for the new arrays
