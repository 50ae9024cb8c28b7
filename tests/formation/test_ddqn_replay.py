"""Double DQN's gradient steps draw their replay batches in one gather
(:func:`mjrescue.agents.ddqn.replay_batches`): the same tensors, the generator left in
the same state, as one ``ReplayBuffer.sample`` call per gradient step."""
from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from mjrescue.agents.ddqn import replay_batches
from stable_baselines3.common.buffers import ReplayBuffer


def _buffer(fill: int, optimize: bool, size: int = 64) -> ReplayBuffer:
    obs = gymnasium.spaces.Box(-1, 1, (5,), np.float32)
    buf = ReplayBuffer(size, obs, gymnasium.spaces.Discrete(5), n_envs=3,
                       optimize_memory_usage=optimize, handle_timeout_termination=not optimize)
    rng = np.random.default_rng(fill)
    for _ in range(fill):
        buf.add(rng.standard_normal((3, 5)).astype(np.float32),
                rng.standard_normal((3, 5)).astype(np.float32), rng.integers(0, 5, (3, 1)),
                rng.standard_normal(3).astype(np.float32), rng.random(3) < 0.2,
                [{"TimeLimit.truncated": bool(rng.random() < 0.5)} for _ in range(3)])
    return buf


@pytest.mark.parametrize("fill,optimize", [(20, False), (100, False), (20, True), (100, True)])
def test_replay_batches_are_the_samples(fill, optimize):
    buf = _buffer(fill, optimize)
    assert buf.full == (fill >= 64)
    np.random.seed(5)
    want = [buf.sample(8) for _ in range(6)]
    after = np.random.rand()
    np.random.seed(5)
    got = replay_batches(buf, 6, 8)
    assert np.random.rand() == after
    assert len(got) == len(want)
    for a, b in zip(want, got):
        for x, y in zip(a, b):
            if x is None:
                assert y is None
            else:
                assert x.dtype == y.dtype and x.shape == y.shape and bool((x == y).all())
                assert y.is_contiguous()
