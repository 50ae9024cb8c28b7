"""Whether the installed MuJoCo and MuJoCo Warp are a pair the Warp backend runs on.

MuJoCo Warp ``X.Y`` converts the ``MjModel`` of MuJoCo ``X.Y``: ``mujoco_warp.put_model``
reads the model's fields by name, and a release reads fields its MuJoCo added
(mujoco-warp 4.0.0 on mujoco 4.2.0's model: ``AttributeError: 'MjModel' object has no
attribute 'nefm0dof'``), although its package metadata allows any ``mujoco>=3.13``.
So a pair is supported when both have the same ``major.minor`` and both lie in the
ranges this project declares (``pyproject.toml``: the core ``mujoco`` requirement and
the ``warp`` extra's ``mujoco-warp``), read here from the installed project's metadata
so that the ranges are written once.

Hand-written because pip checks each package's own metadata only, and MuJoCo Warp's
does not name the MuJoCo release it needs.
"""

from __future__ import annotations

from importlib import metadata

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.version import Version

def declared_ranges() -> dict[str, str]:
    """The version ranges the installed project declares for ``mujoco`` and ``mujoco-warp``
    (an empty range, ``""``, for what it cannot read: a source tree run uninstalled)."""
    try:
        reqs = metadata.requires("mjrescue") or []
    except metadata.PackageNotFoundError:
        reqs = []
    out: dict[str, str] = {}
    for line in reqs:
        r = Requirement(line)
        name = r.name.lower().replace("_", "-")
        if name in ("mujoco", "mujoco-warp") and name not in out:
            # lower bounds first: ">=4.2.0,<4.3"
            out[name] = ",".join(sorted((str(s) for s in r.specifier),
                                        key=lambda s: not s.startswith(">")))
    for k in ("mujoco", "mujoco-warp"):
        out.setdefault(k, "")
    return out


def _install_line(ranges: dict[str, str]) -> str:
    return f"pip install 'mujoco{ranges['mujoco']}' 'mujoco-warp{ranges['mujoco-warp']}'"


def warp_pair_problem(mujoco_version: str | None = None,
                      warp_version: str | None = None) -> str | None:
    """``None`` when the pair is supported, else one line saying what to install.

    The versions default to the installed ones (``mujoco.__version__``, and the
    ``mujoco-warp`` distribution's version); a missing MuJoCo Warp is a problem too.
    """
    ranges = declared_ranges()
    if mujoco_version is None:
        import mujoco
        mujoco_version = mujoco.__version__
    if warp_version is None:
        try:
            warp_version = metadata.version("mujoco-warp")
        except metadata.PackageNotFoundError:
            return ("backend='warp' needs MuJoCo Warp, which is not installed: "
                    f"pip install 'mjrescue[warp]' (or {_install_line(ranges)})")
    mj, mw = Version(mujoco_version), Version(warp_version)
    ok = (mj.release[:2] == mw.release[:2]
          and mj in SpecifierSet(ranges["mujoco"])
          and mw in SpecifierSet(ranges["mujoco-warp"]))
    if ok:
        return None
    return (f"mujoco {mujoco_version} with mujoco-warp {warp_version} is not a pair the Warp "
            f"backend supports (the same minor release, in this project's ranges): "
            f"{_install_line(ranges)}")
