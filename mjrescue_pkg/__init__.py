"""mjrescue: multi-agent formation control, evacuation and fire rescue on MuJoCo.

Subpackages:

- :mod:`mjrescue.models` -- scene descriptions, MJCF assets and builders, layouts;
- :mod:`mjrescue.envs` -- Gymnasium / PettingZoo environments and wrappers;
- :mod:`mjrescue.agents` -- controllers and learners that are not SB3 itself;
- :mod:`mjrescue.train` -- the ``mjrescue`` command.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("mjrescue")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

import os as _os

# Offscreen rendering: EGL unless the user chose a backend. MuJoCo reads the
# variable when it is first imported, so this must run before `import mujoco`.
_os.environ.setdefault("MUJOCO_GL", "egl")
