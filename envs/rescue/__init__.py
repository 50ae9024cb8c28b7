"""Fire brigades in a rescue city: RoboCup Rescue fire spread over a city graph.

``fire``       the ResQ Freiburg fire model (heat, ignition, radiation)
``behaviors``  the eight target behaviours a brigade chooses among
``sim``        the city simulation: fire, brigades, civilians, police, ambulances
``env``        :class:`~.env.RescueCityParallelEnv`, the PettingZoo env
"""
