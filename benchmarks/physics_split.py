"""Entry script: the formation step's MuJoCo splits against eq. 3.1; the code and its manual are
:mod:`mjrescue.train.bench.physics_split` (``main``)."""

import sys

from mjrescue.train.bench.physics_split import main

if __name__ == "__main__":
    sys.exit(main())
