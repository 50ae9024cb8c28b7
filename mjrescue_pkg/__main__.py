"""``python -m mjrescue COMMAND ...``: the ``mjrescue`` command."""

from mjrescue.train.cli import main

# Guarded: worker processes started with "spawn" (sweeps) import the main module.
if __name__ == "__main__":
    raise SystemExit(main())
