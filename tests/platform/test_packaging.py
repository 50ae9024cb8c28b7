"""What the Python ecosystem expects of a package: its licence, citation and type
markers, each agreeing with ``pyproject.toml``."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_the_package_is_marked_typed_and_ships_the_marker():
    """PEP 561: ``py.typed`` beside the top-level package, and in its package data, so
    a wheel carries it (type checkers then read the package's hints)."""
    assert (resources.files("mjrescue") / "py.typed").is_file()
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "py.typed" in data["package-data"]["mjrescue"]


def test_the_citation_file_agrees_with_the_project():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0"
    for key in ("message", "title", "authors", "type"):
        assert cff.get(key), key
    assert str(cff["version"]) == PYPROJECT["version"]
    assert cff["license"] == PYPROJECT["license"]


def test_the_license_is_an_spdx_expression_with_its_file():
    assert PYPROJECT["license"] == "MIT"
    assert PYPROJECT["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
