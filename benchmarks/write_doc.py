"""Entry script: ``docs/benchmarks.md`` from run folders; the code and its manual are
:mod:`mjrescue.train.bench.doc` (``main``)."""

import sys

from mjrescue.train.bench.doc import main

if __name__ == "__main__":
    sys.exit(main())
