import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

# the tests' shared case modules (formation_cases.py) import by name
sys.path.insert(0, str(Path(__file__).parent))
