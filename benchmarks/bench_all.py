"""The whole benchmark suite (same as ``mjrescue bench``)."""

import sys

from mjrescue.train.bench import main

if __name__ == "__main__":
    sys.exit(main())
