"""Presets and task evaluators registered with :mod:`mjrescue.train.registry`."""
