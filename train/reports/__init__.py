"""Reproduction reports registered with :func:`mjrescue.train.registry.register_report`;
every module here is loaded by :func:`mjrescue.train.registry.load_reports` (``mjrescue
reproduce`` and ``mjrescue list``), never by ``mjrescue train``."""
