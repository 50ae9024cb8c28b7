"""The installed dependencies are a set the project runs on.

pip checks each package against its own metadata only; MuJoCo Warp's metadata admits
MuJoCo releases it cannot read (mujoco-warp 4.0.0 on mujoco 4.2.0 fails inside
``put_model``), so the pair is checked here, with the one line a user needs.
"""

from importlib import metadata

import pytest
from packaging.specifiers import SpecifierSet

from mjrescue.envs.warp_support import declared_ranges, warp_pair_problem


def test_the_installed_mujoco_and_mujoco_warp_are_a_supported_pair():
    try:
        metadata.version("mujoco-warp")
    except metadata.PackageNotFoundError:
        pytest.skip("the warp extra is not installed: pip install 'mjrescue[warp]'")
    problem = warp_pair_problem()
    assert problem is None, problem


def test_a_mismatched_pair_is_refused_with_one_line_naming_what_to_install():
    r = declared_ranges()
    msg = warp_pair_problem("4.2.0", "4.0.0")
    assert msg is not None and "\n" not in msg
    assert "mujoco 4.2.0 with mujoco-warp 4.0.0" in msg
    assert f"pip install 'mujoco{r['mujoco']}' 'mujoco-warp{r['mujoco-warp']}'" in msg
    # the same minor release, but outside the declared ranges, is refused too
    assert warp_pair_problem("3.17.0", "3.17.0") is not None


def test_the_declared_ranges_admit_one_minor_release_for_both():
    """The core range and the warp extra's range are the same minor release, so any
    resolution pip makes is a supported pair."""
    r = declared_ranges()
    core, warp = SpecifierSet(r["mujoco"]), SpecifierSet(r["mujoco-warp"])
    lows = [s.version for s in core if s.operator == ">="]
    assert lows, f"the core mujoco range {core} has no lower bound"
    major, minor = (int(x) for x in lows[0].split(".")[:2])
    for patch in ("0", "5", "99"):
        v = f"{major}.{minor}.{patch}"
        assert v in core and v in warp, (v, core, warp)
        assert warp_pair_problem(v, v) is None
    for other in (f"{major}.{minor + 1}.0", f"{major}.{minor - 1}.9", f"{major + 1}.0.0"):
        assert other not in core and other not in warp, (other, core, warp)


def test_the_warp_backend_refuses_to_import_on_a_mismatched_pair(monkeypatch):
    """The backend's import raises the guard's line rather than MuJoCo Warp's error."""
    import importlib
    import sys

    import mjrescue.envs.warp_support as ws

    pytest.importorskip("mujoco_warp")
    real = ws.warp_pair_problem
    monkeypatch.setattr(ws, "warp_pair_problem", lambda: real("4.2.0", "4.0.0"))
    monkeypatch.delitem(sys.modules, "mjrescue.envs.formation.engines.warp_batch", raising=False)
    with pytest.raises(ImportError, match="mujoco 4.2.0 with mujoco-warp 4.0.0"):
        importlib.import_module("mjrescue.envs.formation.engines.warp_batch")
    monkeypatch.delitem(sys.modules, "mjrescue.envs.formation.engines.warp_batch", raising=False)
