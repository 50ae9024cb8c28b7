"""Entry script: the rescue city's scaling over sizes; the code and its manual are
:mod:`mjrescue.train.bench.scaling` (``city_main``)."""

import sys

from mjrescue.train.bench.scaling import city_main as main

if __name__ == "__main__":
    sys.exit(main())
