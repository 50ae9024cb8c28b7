"""Entry script: the whole suite, the same as ``mjrescue bench``; the code and its manual are
:mod:`mjrescue.train.bench.suite` (``main``)."""

import sys

from mjrescue.train.bench.suite import main

if __name__ == "__main__":
    sys.exit(main())
