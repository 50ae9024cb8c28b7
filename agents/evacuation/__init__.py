"""Multi-agent evacuation: tabular Q-learning, BFS oracle, waypoint controllers."""
