"""Formation control: point-mass robots hold a formation through obstacles to a goal.

``behaviors``  the Balch & Arkin motor schemas and Algorithm 2 (the FC dynamics)
``kernels``    the compiled (numba) step: sensors, behaviours, controls, rewards
``env``        :class:`~.env.FormationParallelEnv`, the PettingZoo env
``batch``      the compiled task step of many copies (used by ``envs.batched``)
"""
