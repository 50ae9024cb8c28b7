"""Behaviour selectors for the rescue city (fire-brigade study): fixed, random, Q-learning, L_RP.

Every selector answers ``act(sim, k, rng) -> behaviour`` for brigade ``k`` of a
:class:`mjrescue.envs.rescue.sim.RescueSim` at a decision point, and learners get
``learn(sim, decisions, rng)`` after the ``decision_period`` cycles that follow a
round. :func:`run_episode` plays one episode with the same decision schedule as
``mjrescue/RescueCity-v0`` (every ``decision_period`` cycles each brigade decides,
in index order) and returns the final :meth:`RescueSim.metrics`.

Q-learning (the seed's eq. 1, no discount factor)::

    Q[i, a] <- (1 - lr) Q[i, a] + lr (R[j] + Res_a + max_a' Q[j, a'])

- actions: behaviours 1-3 of the seed (0 nearest, 1 most-difficult, 2 easiest);
- state ``i``: ``min(n_states - 1, burning // 4)`` with ``burning`` the number of
  buildings on fire (fieryness 1-3) at the decision; 60 states (the seed's
  figures run to about state 60, "preliminary states" early, "terrible" after 51);
- ``R[j]``: +1 if the number of burning buildings did not grow over the period
  that led to state ``j``, else -1 (the city is "in an appropriate state");
- ``Res_a``: +1 if the brigade's target was extinguished during the period
  (fieryness 5-7: it "did its work well"), -1 if the target burnt out (8), else 0;
- at the episode's end ``max Q[j]`` is 0; ``lr = 0.1``; one table shared by all
  brigades (:attr:`QLearningSelector.shared` documents it);
- offline phase: 50 simulations choosing the 3 behaviours uniformly at random
  (off-policy updates); online phase: 60 simulations with 4 fires and 10
  brigades starting from the offline table, epsilon-greedy (epsilon 0.1);
  evaluation: greedy (the seed: "the maximum value of Q was used").

Learning automata L_RP (one automaton per state, one set shared by all brigades):
6 states by share of burnt buildings (0-2, 2-5, 5-10, 10-20, 20-50, 50-100 %),
8 actions (all behaviours), ``P`` uniform at first. After a behaviour the brigade
gives itself a penalty (``beta = 1``) if a civilian was burnt during the period,
else a penalty if the number of burning buildings grew, else a reward
(``beta = 0``): the seed's pseudo-code. Updates with ``r = 8`` actions, chosen
action ``i``:

- reward: ``p_i <- p_i + a (1 - p_i)``, ``p_j <- (1 - a) p_j`` for ``j != i``;
- penalty (the standard L_RP; the seed prints the two cases swapped):
  ``p_i <- (1 - b) p_i``, ``p_j <- b / (r - 1) + (1 - b) p_j`` for ``j != i``.

``a = 0.1`` and ``b = 0.02`` (a reward-dominant L_RP: with fires that keep growing,
penalties are the common case, and ``b = a`` keeps every automaton near uniform).
Evaluation picks each state's most probable behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mjrescue.envs.rescue.behaviors import N_BEHAVIORS, RANDOM_TARGET


# ----------------------------------------------------------------- episode loop
def run_episode(sim, selector, rng: np.random.Generator, learn: bool = False,
                scenario: dict | None = None) -> dict:
    """One episode on ``sim`` (reset with ``rng``, on ``scenario`` if given: see
    :mod:`mjrescue.envs.rescue.scenarios`); returns the final metrics. A selector
    ``None`` runs the scenario's no-brigade baseline."""
    from mjrescue.envs.rescue.scenarios import reset_kwargs

    sim.reset(rng, brigades=selector is not None, **reset_kwargs(scenario))
    if selector is None:
        sim.run(sim.config.n_cycles)
        return sim.metrics()
    if hasattr(selector, "begin"):
        selector.begin(sim)
    period = sim.config.decision_period
    while not sim.done:
        before = _snapshot(sim)
        decisions = []
        for k in range(sim.n_brigades):
            state = selector.state(sim) if hasattr(selector, "state") else 0
            b = int(selector.act(sim, k, rng))
            sim.set_behavior(k, b)
            decisions.append((k, state, b, int(sim.br_target[k])))
        sim.run(period)
        if learn:
            selector.learn(sim, before, decisions)
    return sim.metrics()


def _snapshot(sim) -> dict:
    return {"burning": len(sim.burning_idx), "burned_civilians": int(sim.civ_burned.sum())}


# ----------------------------------------------------------------- fixed / random
@dataclass
class FixedBehavior:
    """Every brigade always applies ``behavior`` (0-7, or 8 = random target)."""

    behavior: int

    def act(self, sim, k, rng):
        return self.behavior


@dataclass
class RandomBehavior:
    """Each decision applies one of ``behaviors`` (default all eight) uniformly at random."""

    behaviors: tuple[int, ...] = tuple(range(N_BEHAVIORS))

    def act(self, sim, k, rng):
        return self.behaviors[int(rng.integers(len(self.behaviors)))]


RANDOM_TARGETS = FixedBehavior(RANDOM_TARGET)


# ----------------------------------------------------------------- Q-learning
@dataclass
class QLearningSelector:
    """The seed's Q-learning over behaviours 0-2 (see the module docstring)."""

    n_states: int = 60
    """States: ``min(n_states - 1, burning // state_width)``."""
    state_width: int = 4
    """Burning buildings per state."""
    lr: float = 0.1
    """Learning rate ``l_r``."""
    epsilon: float = 0.0
    """Exploration while learning online (0: greedy)."""
    explore_uniform: bool = False
    """Offline phase: choose uniformly at random (the seed's offline rule)."""
    actions: tuple[int, ...] = (0, 1, 2)
    """Behaviours it chooses among (the seed's 1-3: nearest, most difficult, easiest)."""
    shared: bool = True
    """One table for all brigades (the seed's agents share what they learn)."""
    q: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        if self.q is None:
            self.q = np.zeros((self.n_states, len(self.actions)))

    def state(self, sim) -> int:
        return min(self.n_states - 1, len(sim.burning_idx) // self.state_width)

    def act(self, sim, k, rng):
        if self.explore_uniform or (self.epsilon > 0 and rng.random() < self.epsilon):
            return self.actions[int(rng.integers(len(self.actions)))]
        row = self.q[self.state(sim)]
        best = np.flatnonzero(row == row.max())
        return self.actions[int(best[0])]

    def learn(self, sim, before: dict, decisions) -> None:
        j = self.state(sim)
        R = 1.0 if len(sim.burning_idx) <= before["burning"] else -1.0
        future = 0.0 if sim.done else float(self.q[j].max())
        for k, i, b, target in decisions:
            if target >= 0:
                f = int(sim.fieryness[target])
                res = 1.0 if 5 <= f <= 7 else (-1.0 if f == 8 else 0.0)
            else:
                res = 0.0
            a = self.actions.index(b)
            self.q[i, a] = (1 - self.lr) * self.q[i, a] + self.lr * (R + res + future)


# ----------------------------------------------------------------- L_RP automata
STATE_EDGES = np.array([0.02, 0.05, 0.10, 0.20, 0.50])


@dataclass
class LRPAutomata:
    """Six L_RP automata over the eight behaviours (see the module docstring)."""

    a: float = 0.1
    """Reward parameter."""
    b: float = 0.02
    """Penalty parameter."""
    greedy: bool = False
    """Pick the most probable behaviour instead of sampling (evaluation)."""
    p: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        if not (0 < self.a < 1 and 0 <= self.b < 1):
            raise ValueError("LRPAutomata.a must be in (0, 1) and b in [0, 1)")
        if self.p is None:
            self.p = np.full((6, N_BEHAVIORS), 1.0 / N_BEHAVIORS)

    def state(self, sim) -> int:
        return sim.automata_state()

    def act(self, sim, k, rng):
        p = self.p[self.state(sim)]
        if self.greedy:
            return int(np.argmax(p))
        return int(rng.choice(N_BEHAVIORS, p=p / p.sum()))

    def update(self, s: int, i: int, penalty: bool) -> None:
        p = self.p[s]
        r = len(p)
        if penalty:
            new = self.b / (r - 1) + (1 - self.b) * p
            new[i] = (1 - self.b) * p[i]
        else:
            new = (1 - self.a) * p
            new[i] = p[i] + self.a * (1 - p[i])
        self.p[s] = new / new.sum()

    def learn(self, sim, before: dict, decisions) -> None:
        burnt = int(sim.civ_burned.sum()) > before["burned_civilians"]
        grew = len(sim.burning_idx) > before["burning"]
        penalty = burnt or grew
        for k, s, b, target in decisions:
            self.update(s, b, penalty)


# ----------------------------------------------------------------- training
def _learn(sim, selector, seeds, phase: str, log=None) -> None:
    """One learning episode of ``selector`` on ``sim`` per seed, in order; ``log(phase,
    seed, metrics)`` after each."""
    for s in seeds:
        m = run_episode(sim, selector, np.random.default_rng(s), learn=True)
        if log:
            log(phase, s, m)


def train_qlearning(make_sim, seeds_offline, seeds_online, make_online_sim=None,
                    lr: float = 0.1, epsilon: float = 0.1, log=None) -> tuple[QLearningSelector,
                                                                                 np.ndarray,
                                                                                 np.ndarray]:
    """The seed's two phases; returns the selector and the Q tables after each phase."""
    q = QLearningSelector(lr=lr, explore_uniform=True)
    _learn(make_sim(), q, seeds_offline, "offline", log)
    q_off = q.q.copy()
    q.explore_uniform = False
    q.epsilon = epsilon
    _learn((make_online_sim or make_sim)(), q, seeds_online, "online", log)
    q.epsilon = 0.0
    return q, q_off, q.q.copy()


def train_automata(make_sim, seeds, a: float = 0.1, b: float = 0.02, log=None) -> LRPAutomata:
    la = LRPAutomata(a=a, b=b)
    _learn(make_sim(), la, seeds, "automata", log)
    la.greedy = True
    return la


# ----------------------------------------------------------------- scenario-level selector
@dataclass
class ContextSelector:
    """One behaviour per episode, chosen from the scenario's features at cycle 0.

    For each behaviour a ridge regression (``ridge`` on standardised
    :func:`~mjrescue.envs.rescue.scenarios.scenario_features`, plus an intercept)
    predicts the episode's cost (fiery buildings + ``civilian_weight`` x burnt
    civilians, the env reward's weights) from the training scenarios' outcomes of
    every fixed behaviour; all brigades apply the behaviour with the lowest predicted
    cost for the whole episode. A contextual bandit with full feedback.
    """

    ridge: float = 1.0
    civilian_weight: float = 10.0
    mean: np.ndarray = field(default=None)
    scale: np.ndarray = field(default=None)
    coef: np.ndarray = field(default=None)  # (n_features + 1, n_behaviours)
    _choice: int = 0

    def fit(self, X: np.ndarray, cost: np.ndarray) -> "ContextSelector":
        """``X``: (n, features); ``cost``: (n, behaviours)."""
        X = np.asarray(X, float)
        self.mean, self.scale = X.mean(axis=0), X.std(axis=0) + 1e-9
        Z = np.c_[np.ones(len(X)), (X - self.mean) / self.scale]
        R = self.ridge * np.eye(Z.shape[1])
        R[0, 0] = 0.0
        self.coef = np.linalg.solve(Z.T @ Z + R, Z.T @ np.asarray(cost, float))
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        z = np.r_[1.0, (np.asarray(x, float) - self.mean) / self.scale]
        return z @ self.coef

    def choose(self, x: np.ndarray) -> int:
        return int(np.argmin(self.predict(x)))

    def begin(self, sim) -> None:
        from mjrescue.envs.rescue.scenarios import scenario_features

        self._choice = self.choose(scenario_features(sim.city, sim.ignited))

    def act(self, sim, k, rng):
        return self._choice


# ----------------------------------------------------------------- greedy lookahead
def run_lookahead(sim, rng: np.random.Generator, scenario: dict | None = None,
                  every: int = 25, horizon: int = 50, civilian_weight: float = 10.0,
                  behaviors=tuple(range(N_BEHAVIORS)), peek: bool = True,
                  planner_seed=0, samples: int = 1) -> tuple[dict, list[int]]:
    """Per-decision greedy lookahead: every ``every`` cycles, from a snapshot of the
    whole state, each behaviour is played by all brigades for ``horizon`` cycles (or
    to the end; decided every ``decision_period`` cycles as in :func:`run_episode`);
    the one with the lowest cost (new fiery buildings + ``civilian_weight`` x new
    burnt civilians) is applied for the next ``every`` cycles. Returns the final
    metrics and the behaviours chosen.

    What the trial rollouts see:

    * ``peek=True``: the snapshot's own random generator, so each trial sees the noise
      the played cycles will see (fire ignition draws, target ties): a hindsight
      bound, not a controller that could run live;
    * ``peek=False``: noise of their own, drawn at each decision from a planner
      generator seeded with ``planner_seed`` and the same for every candidate (common
      random numbers, so candidates differ by their behaviour alone), the episode's
      generator untouched: ``samples`` rollouts per candidate on as many noise draws,
      the cost their mean. This is a model-predictive controller a live commander with
      the true state and the simulator could run.
    """
    from mjrescue.envs.rescue.scenarios import reset_kwargs

    sim.reset(rng, **reset_kwargs(scenario))
    planner = None if peek else np.random.default_rng(planner_seed)
    n = sim.config.n_cycles
    chosen = []
    while not sim.done:
        noise = None if planner is None else [planner_noise(sim, planner)
                                              for _ in range(int(samples))]
        costs = planner_costs(sim, horizon, civilian_weight, noise, behaviors)
        best = behaviors[int(np.argmin(costs))]
        _play(sim, best, min(every, n - sim.cycle))
        chosen.append(int(best))
    return sim.metrics(), chosen


def planner_noise(sim, planner: np.random.Generator) -> dict:
    """A generator state of ``sim.rng``'s kind, drawn from ``planner``: the noise of one
    decision's trial rollouts when the lookahead does not peek."""
    return type(sim.rng.bit_generator)(int(planner.integers(2**63))).state


def planner_costs(sim, horizon: int = 50, civilian_weight: float = 10.0, noise=None,
                  behaviors=tuple(range(N_BEHAVIORS))) -> np.ndarray:
    """The lookahead's cost of each of ``behaviors`` from ``sim``'s state: every brigade
    on it for ``horizon`` cycles (or to the end), cost = new fiery buildings +
    ``civilian_weight`` x new burnt civilians. The rollouts run on the state's own
    generator (``noise=None``: the future noise) or on ``noise`` (a generator state, or
    a list of them: the mean over as many rollouts; the same for every behaviour);
    ``sim`` is left as it was."""
    import copy

    st = sim.snapshot()
    m0 = sim.metrics()
    h = min(horizon, sim.config.n_cycles - sim.cycle)
    draws = [None] if noise is None else (noise if isinstance(noise, list) else [noise])
    out = np.zeros(len(behaviors))
    for i, b in enumerate(behaviors):
        for d in draws:
            sim.restore(st)
            if d is not None:
                sim.rng.bit_generator.state = copy.deepcopy(d)
            _play(sim, b, h)
            m = sim.metrics()
            out[i] += (m["fiery_buildings"] - m0["fiery_buildings"]) + civilian_weight * (
                m["burned_civilians"] - m0["burned_civilians"])
    sim.restore(st)
    return out / len(draws)


def _play(sim, behavior: int, cycles: int) -> None:
    """``cycles`` cycles with every brigade on ``behavior``, decided (and its target
    re-picked) every ``decision_period`` cycles as in :func:`run_episode`."""
    end = min(sim.cycle + cycles, sim.config.n_cycles)
    while sim.cycle < end:
        for k in range(sim.n_brigades):
            sim.set_behavior(k, behavior)
        sim.run(min(sim.config.decision_period, end - sim.cycle))


def train_on_scenarios(sim, selector, scenarios, n_episodes: int, checkpoints=(),
                       log=None) -> dict[int, np.ndarray]:
    """``n_episodes`` learning episodes cycling through ``scenarios`` (a training suite);
    returns the learner's table (``q`` or ``p``) after each episode count in
    ``checkpoints``."""
    tables = {}
    for e in range(n_episodes):
        sc = scenarios[e % len(scenarios)]
        rng = np.random.default_rng([sc["suite_seed"], sc["index"], 2, e])
        m = run_episode(sim, selector, rng, learn=True, scenario=sc)
        if log:
            log(e, sc["index"], m)
        if e + 1 in checkpoints:
            tables[e + 1] = (selector.q if hasattr(selector, "q") else selector.p).copy()
    return tables
