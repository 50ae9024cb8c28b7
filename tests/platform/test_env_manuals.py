"""Each evacuation env class carries its own manual, as Gymnasium's envs do
(``gymnasium.envs.classic_control.cartpole.CartPoleEnv``'s docstring): the sections
a user looks for, every argument named, and an observation table as long as the
observation."""

import dataclasses
import inspect
import re

import pytest

from mjrescue.envs.evacuation.grid import (EvacuationGridConfig, EvacuationGridEnv,
                                           EvacuationGridParallelEnv)
from mjrescue.envs.evacuation.physical import EvacuationConfig, EvacuationParallelEnv

SECTIONS = ("Action", "Observation", "Reward", "Episode end", "Arguments")


@pytest.mark.parametrize("cls, config", [(EvacuationGridEnv, EvacuationGridConfig),
                                         (EvacuationGridParallelEnv, EvacuationGridConfig),
                                         (EvacuationParallelEnv, EvacuationConfig)])
def test_env_class_carries_its_manual(cls, config):
    doc = inspect.getdoc(cls)
    assert "module docstring" not in doc
    heads = [line for line in doc.splitlines() if line and not line.startswith(" ")]
    for section in SECTIONS:
        assert any(h.startswith(section) for h in heads), (cls.__name__, section)
    args = doc[doc.index("\nArguments"):]
    for f in dataclasses.fields(config):
        named = f"``{f.name}``" in args or (f.name.startswith("k_") and "``k_*``" in args)
        assert named, (cls.__name__, f.name)


def test_physical_manual_observation_table_covers_the_observation():
    doc = inspect.getdoc(EvacuationParallelEnv)
    table = doc[doc.index("Observation"):doc.index("Reward")]
    rows = [tuple(int(v) for v in m.groups(default=m.group(1)))
            for m in re.finditer(r"^\s{4}(\d+)(?:-(\d+))?\s{2,}", table, re.M)]
    covered = sorted(i for a, b in rows for i in range(a, b + 1))
    env = EvacuationParallelEnv()
    dim = env.observation_space(env.possible_agents[0]).shape[0]
    assert covered == list(range(dim))
