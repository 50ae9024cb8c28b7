"""Formation control: point-mass robots hold a formation through obstacles to a goal.

``behaviors``  the Balch & Arkin motor schemas and Algorithm 2 (the FC dynamics)
``config``     :class:`~.config.FormationConfig`, the task's constants
``task``       the named layouts of a step's outputs (reward terms, metrics)
``engines``    the compiled single step, the batched step and the Warp step
``env``        :class:`~.env.FormationParallelEnv`, the PettingZoo env
"""
