"""PettingZoo's AEC loop (agents act one after another) on the formation task.

``formation_v0.env()`` is the AEC form (PettingZoo's own conversion of the parallel
env, inside its order-enforcing wrapper): each robot observes and acts in turn, and the
physics steps once every live robot has acted. The action here is the zero residual,
so the behaviour-based controller (FC) drives every robot; a robot that reached the
goal is terminated and must be stepped with ``None``, as PettingZoo's API asks.

    python examples/pettingzoo_aec_loop.py          # one whole episode, seconds
"""

import numpy as np

from mjrescue.envs import formation_v0

env = formation_v0.env(n_agents=3)
env.reset(seed=0)
returns = {agent: 0.0 for agent in env.agents}
turns = 0
for agent in env.agent_iter():
    observation, reward, termination, truncation, info = env.last()
    returns[agent] += reward
    if termination or truncation:
        action = None  # a finished robot is stepped with None
    else:
        action = np.zeros(env.action_space(agent).shape, np.float32)  # zero residual: FC
    env.step(action)
    turns += 1
env.close()
print(f"{turns} turns; return per robot: "
      + ", ".join(f"{a} {r:.1f}" for a, r in returns.items()))
