"""Entry script: env-steps/s over the number of copies; the code and its manual are
:mod:`mjrescue.train.bench.scaling` (``batched_main``)."""

import sys

from mjrescue.train.bench.scaling import batched_main as main

if __name__ == "__main__":
    sys.exit(main())
