"""A custom reward through the config: the formation task's reward terms and their weights.

Every reward term is a config field (``FormationConfig``: ``k_arg`` the robot that
reaches the goal, ``k_grg`` every robot when one reaches it, ``k_oc`` a step touching an
obstacle, ``k_fd`` the formation displacement at the end), and every step's ``info``
returns each term (``reward_arg``, ``reward_grg``, ``reward_oc``, ``reward_fd``), as
Gymnasium's MuJoCo envs do. The same episode (FC driving, seed 0) is scored here under
the default weights and under custom ones; the command line takes the same fields:
``mjrescue train formation-exp2 --set k_oc=1.5 --set k_fd=1``.

    python examples/custom_reward.py          # two whole episodes, seconds
"""

from collections import Counter

from mjrescue.agents.controllers import get_controller
from mjrescue.envs import formation_v0

TERMS = ("reward_arg", "reward_grg", "reward_oc", "reward_fd")


def score(**weights) -> Counter:
    """Each reward term summed over the robots and one FC episode (seed 0)."""
    env = formation_v0.parallel_env(**weights)
    obs, _ = env.reset(seed=0)
    act = get_controller("bb", env)
    sums = Counter()
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(act(obs))
        for info in infos.values():
            sums.update({t: info[t] for t in TERMS})
        sums["reward"] += sum(rewards.values())
    env.close()
    return sums


default = score()
custom = score(k_arg=10.0, k_grg=50.0, k_oc=1.5, k_fd=1.0)
print(f"  {'term':12s} {'default weights':>16s} {'custom weights':>16s}")
for t in (*TERMS, "reward"):
    print(f"  {t:12s} {default[t]:16.2f} {custom[t]:16.2f}")

try:  # a misspelt field is refused with the list of valid ones, never ignored
    formation_v0.parallel_env(k_collision=1.0)
except ValueError as err:
    print(f"refused: {str(err)[:90]}...")
