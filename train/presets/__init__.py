"""Presets and task evaluators, one module per study (and the platform's smoke presets),
registered with :func:`mjrescue.train.registry.register_preset` and
:func:`~mjrescue.train.registry.register_evaluator`; every module here is loaded by
:func:`mjrescue.train.registry.load_presets`. Nothing here imports a report."""
