"""Entry script: rescue-city episode timings; the code and its manual are
:mod:`mjrescue.train.bench.rescue_episode` (``main``)."""

import sys

from mjrescue.train.bench.rescue_episode import main

if __name__ == "__main__":
    sys.exit(main())
