"""Pins and the lock file (issue 11 item 11): pyproject.toml allows only versions that
give vss's guarantees, and the environment the suite runs in is the locked one."""

from __future__ import annotations

import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent


def _requirements() -> dict[str, Requirement]:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(meta["dependencies"])
    for extra in meta["optional-dependencies"].values():
        reqs += extra
    return {canonicalize_name(r.name): r for r in map(Requirement, reqs)}


def _lock() -> dict[str, str]:
    out = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, ver = line.partition("==")
            out[canonicalize_name(name)] = ver.strip()
    return out


def test_pins_exclude_versions_that_break_the_store_guarantees():
    reqs = _requirements()
    zarr = reqs["zarr"].specifier
    assert "3.0.8" not in zarr and "3.1.2" not in zarr  # chunk files written in place
    assert "3.1.3" in zarr and "3.1.6" in zarr
    assert "3.2.0" not in zarr  # VerifiedStore subclasses LocalStore: re-test first
    assert "7.0.0" not in reqs["praatio"].specifier  # textgrid_io is not public API


def test_every_requirement_is_locked_and_installed_at_the_locked_version():
    lock = _lock()
    missing = sorted(set(_requirements()) - set(lock))
    assert not missing, (f"requirements.lock lacks {missing}: run 'make lock' after changing "
                         "pyproject.toml")
    for name, req in _requirements().items():
        assert lock[name] in req.specifier, f"{name}=={lock[name]} violates {req}"
    wrong = {}
    for name, ver in lock.items():
        try:
            have = version(name)
        except PackageNotFoundError:
            have = None
        if have != ver:
            wrong[name] = (ver, have)
    assert not wrong, f"installed versions differ from requirements.lock (locked, installed): " \
                      f"{wrong}; run 'make setup' (or 'make lock' if pyproject.toml changed)"
