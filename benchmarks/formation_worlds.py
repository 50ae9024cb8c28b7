"""Entry script: FC's success in the formation study's random worlds; the code and its manual are
:mod:`mjrescue.train.bench.worlds` (``main``)."""

import sys

from mjrescue.train.bench.worlds import main

if __name__ == "__main__":
    sys.exit(main())
