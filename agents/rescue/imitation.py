"""A behaviour selector that imitates the no-peek lookahead planner (DAgger).

The planner (:func:`~mjrescue.agents.rescue.learners.run_lookahead` with
``peek=False``) re-plans every ``every`` cycles with the simulator: it plays each of the
eight behaviours for ``horizon`` cycles on noise of its own and applies the cheapest to
every brigade. :class:`ImitationSelector` makes the same decision, at the same
cycles, from the brigades' observations alone (no simulator at decision time): a
cost-sensitive classifier, one ridge regression per behaviour predicting the planner's
cost of that behaviour from :func:`team_features`, acting on the lowest prediction.
Regressing the planner's costs of all behaviours, not only its choice, is the
cost-sensitive reduction of imitation learning (Ross & Bagnell's AggreVaTe keeps the
expert's cost-to-go of every action); the argmin of the costs is the planner's label.

Training (Ross, Gordon & Bagnell 2011, "A Reduction of Imitation Learning and Structured
Prediction to No-Regret Online Learning", Algorithm 3.1), from the two pieces here:

- round 0 (behaviour cloning): :func:`labelled_episode` with the planner playing, on
  every training scenario; each decision's features and the planner's costs are the
  data;
- round ``i >= 1``: the selector fitted on all data so far (:meth:`ImitationSelector.fit`)
  plays every training scenario through :func:`labelled_episode`, the planner labelling
  the states it reaches; the new data are added and the selector refitted
  (``beta_i = 0`` for ``i >= 1``: the learner alone drives, the usual choice).

The rescue-planner report drives the rounds (each labelled episode a cached trial, run
side by side) and picks a round on validation scenarios by a rule fixed before it looks
at the evaluation suite.

What the selector sees: :func:`team_features`, the mean over brigades of
:func:`mjrescue.envs.rescue.env.observe` (the env's observation: city-wide fire and
civilian counts, each brigade's water and mode, and for each behaviour the target it
would pick, its road distance, temperature and energy) and
:func:`~mjrescue.envs.rescue.scenarios.scenario_features` (the scenario as a commander
sees it at cycle 0). The planner's choice also depends on what no observation holds:
the fire's exact spread over the next 50 cycles and the noise it draws; the selector
can only learn what these features predict of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjrescue.envs.rescue.behaviors import N_BEHAVIORS

from .learners import ContextSelector, _play, planner_costs, planner_noise


def team_features(sim) -> np.ndarray:
    """The selector's input: the brigades' mean observation and the scenario features."""
    from mjrescue.envs.rescue.env import observe
    from mjrescue.envs.rescue.scenarios import scenario_features

    obs = np.mean([observe(sim, k) for k in range(sim.n_brigades)], axis=0)
    return np.concatenate([obs.astype(float), scenario_features(sim.city, sim.ignited)])


@dataclass
class ImitationSelector:
    """Every ``every`` cycles, one behaviour for all brigades: the argmin of the
    per-behaviour cost predicted from :func:`team_features` (see the module doc)."""

    every: int = 25
    ridge: float = 1.0
    model: ContextSelector | None = None
    _choice: int = 0
    _next: int = 0

    def fit(self, X: np.ndarray, cost: np.ndarray) -> "ImitationSelector":
        """``X``: (decisions, features); ``cost``: (decisions, behaviours), the planner's
        costs from each decision's state (relative to the best, so every decision weighs
        by how much the choice matters there)."""
        cost = np.asarray(cost, float)
        self.model = ContextSelector(ridge=self.ridge).fit(
            X, cost - cost.min(axis=1, keepdims=True))
        return self

    def choose(self, sim) -> int:
        if self.model is None:
            raise ValueError("ImitationSelector: fit() it before it acts")
        return self.model.choose(team_features(sim))

    def begin(self, sim) -> None:
        self._next = 0

    def act(self, sim, k, rng):
        if sim.cycle >= self._next:
            self._choice = self.choose(sim)
            self._next = sim.cycle + self.every
        return self._choice


def labelled_episode(sim, scenario: dict, rng: np.random.Generator, planner_seed,
                     selector: ImitationSelector | None = None, every: int = 25,
                     horizon: int = 50, civilian_weight: float = 10.0
                     ) -> tuple[dict, np.ndarray, np.ndarray]:
    """One episode on ``scenario`` in which, every ``every`` cycles, the no-peek planner
    labels the state (its costs of every behaviour, on noise from ``planner_seed``);
    ``selector`` plays (None: the planner plays its own choice). Returns the final
    metrics, the decisions' features and their costs. The played cycles run on
    ``rng`` alone, as :func:`run_episode` does."""
    from mjrescue.envs.rescue.scenarios import reset_kwargs

    sim.reset(rng, **reset_kwargs(scenario))
    planner = np.random.default_rng(planner_seed)
    X, C = [], []
    n = sim.config.n_cycles
    behaviors = tuple(range(N_BEHAVIORS))
    while not sim.done:
        costs = planner_costs(sim, horizon, civilian_weight, planner_noise(sim, planner),
                              behaviors)
        X.append(team_features(sim))
        C.append(costs)
        b = int(np.argmin(costs)) if selector is None else selector.choose(sim)
        _play(sim, b, min(every, n - sim.cycle))
    return sim.metrics(), np.array(X), np.array(C)
