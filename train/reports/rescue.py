"""The rescue city's reports (fire-brigade study, BonabRescue 2010), one module each,
registered when this module is imported, and the city's episode video.

- ``rescue-behaviors`` (:mod:`~mjrescue.train.reports.rescue_behaviors`): fixed
  behaviours, random baselines, learned selectors, a lookahead and the hindsight oracle
  on >= 100 discriminating scenarios; the seed's Figs. 1-4 and 9.
- ``rescue-qlearning`` (:mod:`~mjrescue.train.reports.rescue_qlearning`): the Q values
  per state after the offline and online phases; the seed's Figs. 7-8.
- ``rescue-teams`` (:mod:`~mjrescue.train.reports.rescue_teams`): with police,
  ambulances and the earthquake's collapses, RoboCup's score per behaviour.

Every setting of the reports is fixed before a run: what they share (budgets, seeds,
the training and evaluation trials, the scenario suites and the paired tests) in
:mod:`~mjrescue.train.reports.rescue_trials`, the SB3 learners' settings with the
presets ``rescue-ppo`` and ``rescue-dqn`` in :mod:`mjrescue.train.presets.rescue`, and
each report's own in its module.
"""

from __future__ import annotations

from pathlib import Path

from mjrescue.envs.rescue.behaviors import BEHAVIORS

from ..presets import rescue as _presets  # noqa: F401  (the presets, registered)
from . import rescue_behaviors, rescue_qlearning, rescue_teams  # noqa: F401  (registered)
from .rescue_trials import EVAL_SEED0


def write_episode_video(path: Path, behavior: str = "nearest", seed: int = EVAL_SEED0,
                        every: int = 2, fps: int = 10, **config) -> Path:
    """An MP4 of one episode through the MuJoCo scene (buildings coloured by fieryness)."""
    from mjrescue.envs.rendering import write_mp4
    from mjrescue.envs.rescue.env import RescueCityEnv

    env = RescueCityEnv(render_mode="rgb_array", **config)
    env.reset(seed=seed)
    b = BEHAVIORS.index(behavior)
    sim = env.sim
    for k in range(sim.n_brigades):
        sim.set_behavior(k, b)
    frames = [env.render()]
    while not sim.done:
        sim.run(every)
        frames.append(env.render())
    env.close()
    return write_mp4(frames, path, fps=fps)
