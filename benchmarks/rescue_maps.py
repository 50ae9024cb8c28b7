"""Entry script: the rescue city on RoboCup Rescue maps, build and episode timings; the code
and its manual are :mod:`mjrescue.train.bench.rescue_maps` (``main``)."""

import sys

from mjrescue.train.bench.rescue_maps import main

if __name__ == "__main__":
    sys.exit(main())
