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

Training (:func:`train_dagger`, Ross, Gordon & Bagnell 2011, "A Reduction of Imitation
Learning and Structured Prediction to No-Regret Online Learning", Algorithm 3.1):

- round 0 (behaviour cloning): the planner plays every training scenario; each
  decision's features and the planner's costs are the data;
- round ``i >= 1``: the selector fitted on all data so far plays every training
  scenario; at each of its decisions the planner, from the state the selector
  reached, labels it (the planner's costs); the new data are added, the selector
  refitted (``beta_i = 0`` for ``i >= 1``: the learner alone drives, the usual
  choice);
- after each round the selector is scored on the validation scenarios (mean of the
  planner's own objective: fiery buildings + ``civilian_weight`` x burnt civilians at
  the end); :func:`train_dagger` returns every round's selector and score, so the
  caller picks one by a rule fixed before it looks at the evaluation suite.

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

from dataclasses import dataclass, field

import numpy as np

from mjrescue.envs.rescue.behaviors import N_BEHAVIORS

from .learners import ContextSelector, _play, planner_costs, planner_noise, run_episode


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


@dataclass
class PlannerData:
    """Decisions gathered for imitation: features and the planner's costs."""

    X: list = field(default_factory=list)
    cost: list = field(default_factory=list)

    def add(self, x, c) -> None:
        self.X.append(np.asarray(x, float))
        self.cost.append(np.asarray(c, float))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.X), np.array(self.cost)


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


def score(sim, selector, scenarios, rng_of, civilian_weight: float = 10.0) -> float:
    """Mean end-of-episode cost of ``selector`` on ``scenarios`` (``rng_of(scenario)``:
    each episode's generator)."""
    out = []
    for sc in scenarios:
        m = run_episode(sim, selector, rng_of(sc), scenario=sc)
        out.append(m["fiery_buildings"] + civilian_weight * m["burned_civilians"])
    return float(np.mean(out))


def train_dagger(sim, train_scenarios, val_scenarios, rounds: int, rng_of, planner_seed_of,
                 every: int = 25, horizon: int = 50, ridge: float = 1.0,
                 civilian_weight: float = 10.0, log=None) -> list[dict]:
    """Behaviour cloning then ``rounds`` DAgger rounds (module doc). ``rng_of(sc, r)`` and
    ``planner_seed_of(sc, r)`` give round ``r``'s episode generator and planner seed on
    scenario ``sc``; ``rng_of(sc, None)`` the validation episodes'. Returns, per round,
    ``{"round", "decisions", "val_cost", "selector"}``."""
    data = PlannerData()
    out = []
    selector = None
    for r in range(rounds + 1):
        for sc in train_scenarios:
            _, X, C = labelled_episode(sim, sc, rng_of(sc, r), planner_seed_of(sc, r),
                                       selector=selector, every=every, horizon=horizon,
                                       civilian_weight=civilian_weight)
            for x, c in zip(X, C):
                data.add(x, c)
        selector = ImitationSelector(every=every, ridge=ridge).fit(*data.arrays())
        val = score(sim, selector, val_scenarios, lambda sc: rng_of(sc, None),
                    civilian_weight)
        out.append({"round": r, "decisions": len(data.X), "val_cost": val,
                    "selector": selector})
        if log:
            log(out[-1])
    return out
