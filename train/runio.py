"""Run folders: atomic writes (JSON, CSV, text, figures) and the provenance every run records."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from mjrescue.models.atomic import (  # noqa: F401  (re-exported: one helper everywhere)
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    save_figure,
    save_image,
    save_model,
)

_PACKAGES = ("mjrescue", "mujoco", "dm-control", "gymnasium", "pettingzoo",
             "stable-baselines3", "torch", "numpy", "scipy", "statsmodels", "numba")


def _jsonable(x: Any):
    """``x`` as plain JSON values; NaN and infinities (undefined figures) become ``None``.

    Strict JSON has no NaN/Infinity (``json.dumps`` would write the non-standard
    tokens ``NaN``/``Infinity``, which strict readers reject), so every JSON file the
    project writes carries ``null`` for a figure that is not defined, e.g.
    ``iterations_to_goal`` of a run in which nothing reached the goal.
    """
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


_FLOAT_TAG = "__float__"
_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _tag_nonfinite(x: Any):
    # for caches that must give back exactly what was stored: NaN/inf as a tagged object
    if isinstance(x, dict):
        return {k: _tag_nonfinite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_tag_nonfinite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return {_FLOAT_TAG: "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")}
    return x


def _untag_nonfinite(x: Any):
    if isinstance(x, dict):
        if len(x) == 1 and _FLOAT_TAG in x and x[_FLOAT_TAG] in _NONFINITE:
            return _NONFINITE[x[_FLOAT_TAG]]
        return {k: _untag_nonfinite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_untag_nonfinite(v) for v in x]
    return x


def to_exact_json(obj: Any):
    """``obj`` as plain JSON values that keep NaN/inf (as ``{"__float__": "nan"}``)."""
    import numpy as np

    def plain(x):
        if isinstance(x, dict):
            return {str(k): plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, np.ndarray):
            return plain(x.tolist())
        if isinstance(x, (float, np.floating)):
            return float(x)
        return _jsonable(x)

    return _tag_nonfinite(plain(obj))


def from_exact_json(obj: Any):
    """The inverse of :func:`to_exact_json` (tagged NaN/inf back to floats)."""
    return _untag_nonfinite(obj)


def dumps_strict(obj: Any, exact: bool = False, **kwargs) -> str:
    """Strict JSON text of ``obj`` (never the tokens NaN/Infinity).

    Undefined figures (NaN, infinities) are written as ``null``, or, with
    ``exact=True`` (for caches read back by the code: the sweep's trial cache,
    evaluation caches), as ``{"__float__": "nan"}`` so that :func:`loads_strict`
    with ``exact=True`` gives back exactly what was written.
    """
    return json.dumps(to_exact_json(obj) if exact else _jsonable(obj), allow_nan=False,
                      **kwargs)


def loads_strict(text: str, exact: bool = False) -> Any:
    """Parse JSON text (``exact=True``: tagged NaN/inf back to floats)."""
    obj = json.loads(text)
    return from_exact_json(obj) if exact else obj


def write_json(path: str | Path, obj: Any, exact: bool = False) -> Path:
    """Write ``obj`` as strict JSON, atomically (undefined figures: see :func:`dumps_strict`)."""
    return atomic_write_text(path, dumps_strict(obj, exact=exact, indent=2, sort_keys=True)
                             + "\n")


def read_json(path: str | Path, exact: bool = False) -> Any:
    """Read a JSON file (``exact=True``: written with ``write_json(..., exact=True)``)."""
    path = Path(path)
    try:
        return loads_strict(path.read_text(), exact=exact)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is corrupt (not valid JSON: {err}); delete it or rerun") from err


def git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None
    except Exception:
        return None


def provenance() -> dict[str, Any]:
    """Package versions, git commit and machine, for ``config.json`` and reports."""
    versions = {}
    for p in _PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            versions[p] = None
    return {
        "versions": versions,
        "git_commit": git_commit(),
        "machine": machine_description(),
    }


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"
