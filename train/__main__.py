from .cli import main

# Guarded: worker processes started with "spawn" (sweeps) import the main module.
if __name__ == "__main__":
    raise SystemExit(main())
