"""Entry script: cProfile of the formation and batched steps; the code and its manual are
:mod:`mjrescue.train.bench.profiling` (``main``)."""

import sys

from mjrescue.train.bench.profiling import main

if __name__ == "__main__":
    sys.exit(main())
