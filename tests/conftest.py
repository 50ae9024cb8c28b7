import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

# the tests' shared modules import by name: the formation cases (formation_cases.py) and
# the reliability helpers (run_helpers.py)
HERE = Path(__file__).parent
for folder in ("formation", "reliability"):
    sys.path.insert(0, str(HERE / folder))
