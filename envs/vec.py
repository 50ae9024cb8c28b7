"""Parameter sharing for SB3: a PettingZoo parallel env as a ``VecEnv``.

:class:`ParallelVecEnv` runs ``n_copies`` copies of a parallel env and gives SB3
one slot per (copy, agent): slot ``copy * n_agents + i`` is agent ``i`` of copy
``copy``. One SB3 model acting on all slots is one policy shared by all agents.

What it gets right where SuperSuit (3.11: ``pettingzoo_env_to_vec_env_v1`` then
``concat_vec_envs_v1(..., base_class="stable_baselines3")``) does not: SuperSuit sets
``terminal_observation`` only when every agent of a copy is done, hands SB3
``terminated or truncated`` as ``dones`` with no ``TimeLimit.truncated`` (so a time
limit counts as a terminal state), and stops with an ``AssertionError`` when an agent
leaves before the others (unless the env is wrapped in ``black_death_v3``). Here:

- ``terminal_observation`` is set on every slot whose agent finished this step,
  and ``TimeLimit.truncated`` is ``True`` exactly when the agent was truncated
  (time limit, physics error) and not terminated, so SB3 bootstraps from the
  value of the terminal observation there and only there;
- agents that leave early: their slot reports ``done`` once, then sits idle
  (zero observation, zero reward, ``info["active"] = False``) until the copy's
  episode ends; when the copy resets, an idle slot reports ``done`` again with a
  zero ``terminal_observation`` so that on-policy returns never run from the
  idle stretch into the next episode;
- episode statistics: one ``info["episode"] = {"r", "l", "t"}`` per *copy*
  episode (``r`` is the mean over agents of their undiscounted return, ``l`` the
  copy's episode length in env steps), placed in the copy's first slot, so
  SB3's ``ep_rew_mean`` / ``ep_len_mean`` are not multiplied by the agent count.
  Task metrics the env reports in ``info`` under ``episode_metrics`` at an
  agent's last step are averaged into the same dict.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv


class ParallelVecEnv(VecEnv):
    def __init__(self, env_fns: Sequence[Callable[[], Any]]):
        if not env_fns:
            raise ValueError("ParallelVecEnv needs at least one env factory")
        self.envs = [fn() for fn in env_fns]
        first = self.envs[0]
        self.agents = list(first.possible_agents)
        for e in self.envs[1:]:
            if list(e.possible_agents) != self.agents:
                raise ValueError("all copies must have the same possible_agents")
        self.n_agents = len(self.agents)
        self.n_copies = len(self.envs)
        obs_space = first.observation_space(self.agents[0])
        act_space = first.action_space(self.agents[0])
        for a in self.agents:
            if first.observation_space(a) != obs_space or first.action_space(a) != act_space:
                raise ValueError("parameter sharing needs the same spaces for every agent")
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)
        self.render_mode = getattr(first, "render_mode", None)
        self._actions = None
        self._obs = np.zeros((self.num_envs, *obs_space.shape), dtype=obs_space.dtype)
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.n_copies, dtype=np.int64)
        self._metrics: list[list[dict]] = [[] for _ in range(self.n_copies)]
        self._t0 = time.time()
        self._discrete = isinstance(act_space, gymnasium.spaces.Discrete)

    # --------------------------------------------------------------- helpers
    def _slot(self, c: int, agent: str) -> int:
        return c * self.n_agents + self.agents.index(agent)

    def _reset_copy(self, c: int, seed: int | None = None) -> list[dict]:
        obs, infos = self.envs[c].reset(seed=seed)
        sl = slice(c * self.n_agents, (c + 1) * self.n_agents)
        self._obs[sl] = 0
        out = [{} for _ in range(self.n_agents)]
        for a, o in obs.items():
            self._obs[self._slot(c, a)] = o
        for a, info in infos.items():
            out[self.agents.index(a)] = dict(info)
        self._returns[sl] = 0.0
        self._lengths[c] = 0
        self._metrics[c] = []
        return out

    # ------------------------------------------------------------ VecEnv API
    def reset(self):
        self.reset_infos = []
        for c in range(self.n_copies):
            seed = self._seeds[c * self.n_agents] if self._seeds else None
            self.reset_infos.extend(self._reset_copy(c, seed))
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        rews = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for c, env in enumerate(self.envs):
            live = list(env.agents)
            acts = {}
            for a in live:
                act = self._actions[self._slot(c, a)]
                acts[a] = int(act) if self._discrete else act
            obs, rew, term, trunc, info = env.step(acts)
            self._lengths[c] += 1
            for a in live:
                s = self._slot(c, a)
                r = float(rew.get(a, 0.0))
                rews[s] = r
                self._returns[s] += r
                inf = dict(info.get(a, {}))
                inf["active"] = True
                o = obs.get(a)
                if o is not None:
                    self._obs[s] = o
                if term.get(a, False) or trunc.get(a, False):
                    dones[s] = True
                    inf["terminal_observation"] = np.array(self._obs[s])
                    inf["TimeLimit.truncated"] = bool(trunc.get(a, False)) and not bool(
                        term.get(a, False))
                    if "episode_metrics" in inf:
                        self._metrics[c].append(inf["episode_metrics"])
                    self._obs[s] = 0
                infos[s] = inf
            for a in self.agents:
                s = self._slot(c, a)
                if a not in live:
                    infos[s] = {"active": False}
            if not env.agents:
                # copy finished: close its statistics, reset, and end idle slots
                sl = slice(c * self.n_agents, (c + 1) * self.n_agents)
                ep = {"r": float(np.mean(self._returns[sl])), "l": int(self._lengths[c]),
                      "t": round(time.time() - self._t0, 6)}
                for key in sorted({k for m in self._metrics[c] for k in m}):
                    vals = [m[key] for m in self._metrics[c] if key in m]
                    ep[key] = float(np.mean(vals))
                for a in self.agents:
                    s = self._slot(c, a)
                    if a not in live:
                        dones[s] = True
                        infos[s]["terminal_observation"] = np.zeros_like(self._obs[s])
                        infos[s]["TimeLimit.truncated"] = False
                infos[c * self.n_agents]["episode"] = ep
                reset_infos = self._reset_copy(c)
                for k in range(self.n_agents):
                    infos[c * self.n_agents + k]["reset_info"] = reset_infos[k]
        return self._obs.copy(), rews, dones, infos

    def close(self) -> None:
        for e in self.envs:
            e.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [e.render_frame() if hasattr(e, "render_frame") else e.render() for e in self.envs]

    # attribute plumbing: indices are slots; each maps to its copy
    def _copies(self, indices) -> list[Any]:
        idx = self._get_indices(indices)
        return [self.envs[i // self.n_agents] for i in idx]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(e, attr_name) for e in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for e in self._copies(indices):
            setattr(e, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        return [getattr(e, method_name)(*method_args, **method_kwargs)
                for e in self._copies(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def make_vec_env(make_parallel: Callable[[], Any], n_copies: int = 1) -> ParallelVecEnv:
    """``n_copies`` copies of ``make_parallel()`` as one parameter-sharing VecEnv."""
    if not isinstance(n_copies, int) or n_copies < 1:
        raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
    return ParallelVecEnv([make_parallel for _ in range(n_copies)])
