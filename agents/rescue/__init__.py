"""Fire brigades: behaviour selectors (Q-learning, learning automata, fixed, random)."""
