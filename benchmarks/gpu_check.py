"""Entry script: the GPU check (run it through ``benchmarks/gpu_check.sh``); the code and its manual are
:mod:`mjrescue.train.bench.gpu_check` (``main``)."""

import sys

from mjrescue.train.bench.gpu_check import main

if __name__ == "__main__":
    sys.exit(main())
