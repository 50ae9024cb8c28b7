"""Entry script: ``make mutation``: cosmic-ray scores of the core modules; the code and its manual are
:mod:`mjrescue.train.bench.mutation` (``main``)."""

import sys

from mjrescue.train.bench.mutation import main

if __name__ == "__main__":
    sys.exit(main())
