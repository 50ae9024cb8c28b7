"""Reproduction reports registered with :func:`mjrescue.train.registry.register_report`."""
