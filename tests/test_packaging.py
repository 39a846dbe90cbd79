"""The install ships every package and data file the code loads (a non-editable ``pip install .``)."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOP = ("agents", "world", "protocol", "launch", "analysis", "viewing", "experiments")


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]


def test_every_package_is_listed():
    found = sorted(".".join(p.parent.relative_to(ROOT).parts) for top in TOP for p in (ROOT / top).rglob("__init__.py"))
    assert sorted(_setuptools()["packages"]) == found


def test_every_data_file_a_package_reads_is_package_data():
    data = _setuptools()["package-data"]
    listed = {path for pkg, patterns in data.items() for pattern in patterns for path in (ROOT / pkg).glob(pattern)}
    shipped = [p for top in TOP for p in (ROOT / top).rglob("*") if p.suffix in (".md", ".toml", ".json")]
    assert shipped and not [str(p.relative_to(ROOT)) for p in shipped if p not in listed]
