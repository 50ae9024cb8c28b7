"""Entry script: the ``formation`` section again and again; the code and its manual are
:mod:`mjrescue.train.bench.repeats` (``main``)."""

import sys

from mjrescue.train.bench.repeats import main

if __name__ == "__main__":
    sys.exit(main())
