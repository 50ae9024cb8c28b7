"""The rescue city (fire-brigade study): ``mjrescue/RescueCity-v0`` and ``rescue_city_v0``.

``RescueCityEnv`` (Gymnasium) and ``RescueCityParallelEnv`` (PettingZoo, one agent
per fire brigade, ``from mjrescue.envs import rescue_city_v0``) both drive
:class:`mjrescue.envs.rescue.sim.RescueSim`: the ResQ fire model over a generated
city of 740 buildings, 72 civilians and fire brigades on the road graph. The agents
do not drive; they *choose behaviours* (the BonabRescue 2010 study's question),
and the brigade applies its behaviour whenever it needs a target until its next
decision.

Action (per brigade)
    ``Discrete(8)``, the behaviour of :mod:`mjrescue.envs.rescue.behaviors`:
    0 nearest, 1 most-difficult, 2 easiest, 3 biggest, 4 smallest,
    5 most-dangerous, 6 nearest-civilian, 7 neighbor. Setting it re-picks the
    brigade's target at once (unless it is refilling).

Decisions
    Every ``decision_period`` cycles (default 5) each brigade decides once, in
    index order. ``RescueCity-v0``: **each step is one brigade's decision**; after
    the last brigade's step the city runs ``decision_period`` cycles.
    ``rescue_city_v0``: each parallel step takes every brigade's decision, then the
    city runs ``decision_period`` cycles.

Observation (per brigade, ``Box(0, 1, (51,), float32)``)
    ====== ==================================================================
    index  value
    ====== ==================================================================
    0      cycle / n_cycles
    1      burning buildings (fieryness 1-3) / n_buildings
    2      fire-damaged buildings (fieryness 1-3, 5-8) / n_buildings
    3      burnt civilians / n_civilians
    4      dead civilians / n_civilians
    5      automata state (0-5, by share of burnt buildings) / 5
    6      mean tank level of all brigades
    7      burning buildings / 100, clipped
    8      own tank / tank capacity
    9      1 if refilling
    10     road distance to own target / longest road distance (1: none)
    11-18  one-hot current behaviour
    19+4b  1 if behaviour ``b`` has a target now (b = 0..7)
    20+4b  road distance to that target / longest road distance
    21+4b  its temperature / 1000, clipped
    22+4b  log(1 + its difficulty) / log(1 + 1e6), clipped
    ====== ==================================================================

Reward (team reward; terms in ``info``)
    ``reward_buildings`` = ``-building_penalty`` (1) per building newly damaged by
    fire, ``reward_civilians`` = ``-civilian_penalty`` (10) per civilian newly
    burnt, over the cycles that ran after the step. In ``RescueCity-v0`` only the
    step that closes a decision round runs cycles; the other steps get 0. In
    ``rescue_city_v0`` every brigade gets the round's reward.

Episode end
    ``terminated`` at cycle ``n_cycles`` (default 300; the study's horizon, part of
    the task, so no bootstrapping beyond it), or earlier once nothing burns: the
    remaining cycles then run at once (a city without fire cannot catch fire
    again). ``truncated`` is never set by the env.

Info
    ``brigade`` (whose decision the observation asks for), ``cycle`` and the
    counts of :meth:`RescueSim.metrics` (``fiery_buildings``, ``burned_civilians``,
    ``score_rsl21``, ...). At the episode's end also ``episode_metrics``: fiery
    buildings, burning buildings, burned civilians, civilians alive, their HP share
    and the RSL21 / legacy scores (``mjrescue evaluate`` / ``train`` log them to
    ``metrics.json`` and TensorBoard).

Arguments
    :class:`mjrescue.envs.rescue.sim.RescueConfig` (defaults: the study's map), and
    ``render_mode="rgb_array"``: a top view of the MuJoCo scene of the city
    (model built once per map), buildings coloured by fieryness through
    ``model.geom_rgba`` (grey unburnt, yellow/orange/red burning, blue watered,
    browns extinguished, black burnt out, green those that cannot burn), brigades as
    cyan spheres of 14 m radius (those on one road node side by side round it);
    ``legend()`` lists the colours.
    ``map="path/to/rcrs-server/maps/kobe"`` runs the task on a RoboCup Rescue map
    folder instead of the generated city (:mod:`mjrescue.models.rescue.map_city`):
    the map's buildings (polygon prisms in the scene), road areas, scenario
    (refuges, hydrants, civilians, brigades' start areas, fires where it has them)
    and ``config/*.cfg`` water settings; the other arguments override the map's.
    The observation, actions and rewards are the same; the agents are the map's
    brigades (``n_brigades`` of them, started at the scenario's positions).

Version history
    v0: first version.
"""

from __future__ import annotations

import copy

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mjrescue.envs.rescue.behaviors import N_BEHAVIORS, all_targets

from .sim import REFILL, RescueConfig, RescueSim, make_rescue_config

OBS_DIM = 19 + 4 * N_BEHAVIORS
EPISODE_METRICS = ("fiery_buildings", "burning_buildings", "burned_civilians",
                   "alive_civilians", "civilian_hp_share", "score_rsl21", "score_legacy")
"""Keys of ``info["episode_metrics"]`` at an episode's end."""
FIERY_RGBA = np.array([
    [0.70, 0.70, 0.68, 1.0],  # 0 unburnt
    [1.00, 0.85, 0.20, 1.0],  # 1 heating
    [1.00, 0.50, 0.05, 1.0],  # 2 burning
    [0.85, 0.05, 0.05, 1.0],  # 3 inferno
    [0.35, 0.55, 0.95, 1.0],  # 4 water damage
    [0.60, 0.50, 0.40, 1.0],  # 5 minor damage
    [0.45, 0.35, 0.28, 1.0],  # 6 moderate damage
    [0.30, 0.22, 0.18, 1.0],  # 7 severe damage
    [0.08, 0.08, 0.08, 1.0],  # 8 burnt out
], dtype=np.float32)
#: Buildings that cannot burn (``city.inflammable`` False).
NONFLAMMABLE_RGBA = (0.25, 0.65, 0.30, 1.0)
#: The fire brigades in rendered frames: radius (m) and colour.
BRIGADE_DRAWN_RADIUS = 14.0
BRIGADE_RGBA = (0.0, 0.85, 1.0, 1.0)


def _behavior_action(action, who: str) -> int:
    """An integer behaviour 0..7 from ``action`` (int or integer-valued array), else ValueError."""
    a = np.asarray(action)
    if a.size != 1 or a.dtype.kind not in "iub":
        if a.size == 1 and a.dtype.kind == "f" and np.isfinite(a) and float(a) == int(a):
            a = a.astype(np.int64)
        else:
            raise ValueError(f"action of {who} must be an integer behaviour in "
                             f"0..{N_BEHAVIORS - 1}, got {action!r}")
    v = int(a.reshape(()))
    if not 0 <= v < N_BEHAVIORS:
        raise ValueError(f"action of {who} must be in 0..{N_BEHAVIORS - 1}, got {action!r}")
    return v


def observe(sim, k: int, max_dist: float | None = None) -> np.ndarray:
    """Brigade ``k``'s observation of ``sim`` (:data:`OBS_DIM` numbers in [0, 1], laid
    out in the module docstring); ``max_dist`` scales road distances (default: the
    city's road diameter). Reads the state only: no random draw."""
    cfg = sim.config
    max_dist = sim.city.road_diameter if max_dist is None else max_dist
    m = sim.metrics()
    n_b = len(sim.ordinary)
    n_c = max(1, cfg.n_civilians)
    o = np.zeros(OBS_DIM, dtype=np.float32)
    o[0] = sim.cycle / cfg.n_cycles
    o[1] = m["burning_buildings"] / n_b
    o[2] = m["fiery_buildings"] / n_b
    o[3] = m["burned_civilians"] / n_c
    o[4] = m["dead_civilians"] / n_c
    o[5] = sim.automata_state() / 5.0
    o[6] = float(np.mean(sim.br_water)) / cfg.tank
    o[7] = m["burning_buildings"] / 100.0
    o[8] = sim.br_water[k] / cfg.tank
    o[9] = float(sim.br_mode[k] == REFILL)
    t = int(sim.br_target[k])
    o[10] = 1.0 if t < 0 else sim.road_distance(k, np.array([t]))[0] / max_dist
    o[11 + int(sim.br_behavior[k]) % N_BEHAVIORS] = 1.0
    targets = all_targets(sim, k, sim.rng)
    for b, tb in enumerate(targets):
        if tb < 0:
            o[20 + 4 * b] = 1.0
            continue
        o[19 + 4 * b] = 1.0
        o[20 + 4 * b] = sim.road_distance(k, np.array([tb]))[0] / max_dist
        o[21 + 4 * b] = sim.fire.temperature[tb] / 1000.0
        o[22 + 4 * b] = np.log1p(sim.fire.energy[tb] / 20.0) / np.log1p(1e6)
    np.clip(o, 0.0, 1.0, out=o)
    return o


class _RescueCore:
    """Shared state and observation/render code of both env flavours."""

    def invariants(self) -> list[str]:
        """Map invariants (see :meth:`mjrescue.models.rescue.city.City.invariants`); empty is good."""
        return self.sim.city.invariants()

    def _init_core(self, config: RescueConfig, render_mode: str | None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self.sim = RescueSim(config)
        self._max_dist = self.sim.city.road_diameter
        self._model = None
        self._data = None
        self._renderer = None
        self._fiery_prev = 0
        self._burnt_prev = 0
        # whether an episode is running: set by reset() alone, so a subclass that
        # overrides a hook (``_start``, ``_observe``) cannot end its episodes early
        self._started = False

    # -- MuJoCo scene (built once per map; this env's copy only changes colours) --
    @property
    def model(self):
        if self._model is None:
            import mujoco

            base, index = self.sim.city.model()
            self._model = copy.copy(base)
            self._index = index
            self._data = mujoco.MjData(self._model)
            self._bgeom = np.array([
                mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_GEOM, b.name)
                for b in self.sim.city.scene.buildings])
            # the brigades drawn large and in one colour of their own (their sphere only
            # shows: the city's dynamics do not run through MuJoCo); a 6 m sphere over a
            # city of a kilometre is a pixel or two
            g = np.asarray(self._index.agent_geom)
            self._model.geom_size[g, 0] = BRIGADE_DRAWN_RADIUS
            self._model.geom_rgba[g] = BRIGADE_RGBA
        return self._model

    def legend(self) -> list:
        """What the colours of a rendered frame mean (:func:`~mjrescue.envs.rendering.
        draw_legend` items): the buildings' fire states, the ones that cannot burn and
        the fire brigades."""
        f = FIERY_RGBA
        return [("unburnt", tuple(f[0][:3]), "square"),
                ("heating / burning", tuple(f[1][:3]), "square"),
                ("burning hard", tuple(f[2][:3]), "square"),
                ("inferno", tuple(f[3][:3]), "square"),
                ("watered (put out)", tuple(f[4][:3]), "square"),
                ("fire-damaged, out", tuple(f[6][:3]), "square"),
                ("burnt out", tuple(f[8][:3]), "square"),
                ("cannot burn", NONFLAMMABLE_RGBA[:3], "square"),
                ("fire brigade", BRIGADE_RGBA[:3], "disc")]

    def _render_frame(self) -> np.ndarray:
        import mujoco

        from ..rendering import SceneRenderer

        model = self.model
        sim = self.sim
        f = sim.fieryness
        rgba = FIERY_RGBA[f].copy()
        rgba[~sim.city.inflammable] = NONFLAMMABLE_RGBA
        model.geom_rgba[self._bgeom] = rgba
        xy = sim.city.node_xy[sim.br_node].astype(np.float64)
        # brigades on one road node are drawn side by side round it (else one sphere
        # hides the others: all five leave the station together)
        for node in np.unique(sim.br_node):
            on = np.flatnonzero(sim.br_node == node)
            if len(on) > 1:
                a = 2 * np.pi * np.arange(len(on)) / len(on)
                xy[on] += 1.2 * BRIGADE_DRAWN_RADIUS * np.stack([np.cos(a), np.sin(a)], 1)
        qadr = self._index.agent_qpos
        self._data.qpos[qadr[:, 0]] = xy[:, 0]
        self._data.qpos[qadr[:, 1]] = xy[:, 1]
        mujoco.mj_kinematics(model, self._data)
        mujoco.mj_camlight(model, self._data)
        if self._renderer is None:
            self._renderer = SceneRenderer(model, width=self.config.render_width,
                                           height=self.config.render_height)
        return self._renderer.render(self._data, camera="top")

    def _close_core(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- observation / reward -------------------------------------------------
    def _observe(self, k: int) -> np.ndarray:
        return observe(self.sim, k, self._max_dist)

    def _advance(self) -> tuple[float, dict]:
        """Run one decision period (or the rest, once nothing burns)."""
        sim, cfg = self.sim, self.config
        sim.run(cfg.decision_period)
        if len(sim.burning_idx) == 0:
            sim.run(cfg.n_cycles - sim.cycle)
        m = sim.metrics()
        d_b = m["fiery_buildings"] - self._fiery_prev
        d_c = m["burned_civilians"] - self._burnt_prev
        self._fiery_prev, self._burnt_prev = m["fiery_buildings"], m["burned_civilians"]
        terms = {"reward_buildings": -cfg.building_penalty * d_b,
                 "reward_civilians": -cfg.civilian_penalty * d_c}
        return float(sum(terms.values())), terms

    def _start(self, rng: np.random.Generator) -> None:
        """Draw a new episode into the simulator (a hook: the suite env draws scenarios)."""
        self.sim.reset(rng)
        m = self.sim.metrics()
        self._fiery_prev, self._burnt_prev = m["fiery_buildings"], m["burned_civilians"]

    def _info(self, k: int, terms: dict | None = None) -> dict:
        info = {"brigade": int(k), "cycle": int(self.sim.cycle)}
        info.update(self.sim.metrics())
        info.update(terms or {"reward_buildings": 0.0, "reward_civilians": 0.0})
        if self.sim.done:
            m = self.sim.metrics()
            info["episode_metrics"] = {k: float(m[k]) for k in EPISODE_METRICS}
        return info

    @property
    def _finished(self) -> bool:
        """No episode to step: none started yet (no reset) or the current one ended."""
        return not self._started or self.sim.done


class RescueCityEnv(_RescueCore, gymnasium.Env):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, config: RescueConfig | None = None, *, render_mode: str | None = None,
                 **kwargs):
        self._init_core(make_rescue_config(config, **kwargs), render_mode)
        self.action_space = spaces.Discrete(N_BEHAVIORS)
        self.observation_space = spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
        self._k = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._start(self.np_random)
        self._started = True
        self._k = 0
        return self._observe(0), self._info(0)

    def step(self, action):
        if self._finished:
            raise RuntimeError("step() before reset() or after the episode ended; call "
                               "reset()")
        a = _behavior_action(action, f"brigade_{self._k}")
        self.sim.set_behavior(self._k, a)
        self._k += 1
        reward, terms = 0.0, None
        if self._k == self.sim.n_brigades:
            reward, terms = self._advance()
            self._k = 0
        done = self._finished
        return self._observe(self._k), reward, done, False, self._info(self._k, terms)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render_frame()

    def close(self):
        self._close_core()


class RescueCityParallelEnv(_RescueCore, ParallelEnv):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4, "name": "rescue_city_v0",
                "is_parallelizable": True}

    def __init__(self, config: RescueConfig | None = None, *, render_mode: str | None = None,
                 **kwargs):
        self._init_core(make_rescue_config(config, **kwargs), render_mode)
        self.possible_agents = [f"brigade_{i}" for i in range(self.config.n_brigades)]
        self.agents = []
        self._obs_space = spaces.Box(0.0, 1.0, (OBS_DIM,), np.float32)
        self._act_space = spaces.Discrete(N_BEHAVIORS)
        self._np_random = None

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, _ = gymnasium.utils.seeding.np_random(None)
        return self._np_random

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or self._np_random is None:
            self._np_random, _ = gymnasium.utils.seeding.np_random(seed)
        self._start(self._np_random)
        self._started = True
        self.agents = list(self.possible_agents)
        obs = {a: self._observe(i) for i, a in enumerate(self.agents)}
        infos = {a: self._info(i) for i, a in enumerate(self.agents)}
        return obs, infos

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() before reset() or after the episode ended; call "
                               "reset()")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}; agents: {self.agents}")
        acts = []
        for a in self.possible_agents:
            if a not in actions:
                raise ValueError(f"missing action for {a}")
            acts.append(_behavior_action(actions[a], a))
        for i, act in enumerate(acts):
            self.sim.set_behavior(i, act)
        reward, terms = self._advance()
        done = self._finished
        agents = list(self.agents)
        obs = {a: self._observe(i) for i, a in enumerate(agents)}
        rew = {a: reward for a in agents}
        term = {a: done for a in agents}
        trunc = {a: False for a in agents}
        infos = {a: self._info(i, terms) for i, a in enumerate(agents)}
        if done:
            self.agents = []
        return obs, rew, term, trunc, infos

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render_frame()

    @property
    def state_space(self) -> spaces.Box:
        """The space of :meth:`state`: every brigade's observation space, concatenated."""
        n = len(self.possible_agents)
        return spaces.Box(0.0, 1.0, (n * OBS_DIM,), np.float32)

    def state(self) -> np.ndarray:
        """The global state: every brigade's observation, concatenated in agent order (as
        PettingZoo's MPE envs define it)."""
        return np.concatenate([self._observe(i) for i in range(self.sim.n_brigades)])

    def close(self):
        self._close_core()


def parallel_env(render_mode: str | None = None, **kwargs) -> RescueCityParallelEnv:
    """``rescue_city_v0.parallel_env(**config)``: see :class:`RescueCityParallelEnv`."""
    return RescueCityParallelEnv(render_mode=render_mode, **kwargs)
