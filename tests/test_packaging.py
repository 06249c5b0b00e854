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


def test_the_wheel_carries_three_js_and_the_flows_and_serves_them_installed(tmp_path):
    """A wheel built from the checkout (issue 24): three.js vendored with its licence, the
    flows under the package's own name (no top-level 'flows'), vss's licence; unpacked
    away from the checkout, the viewer finds its three.js and the flows import."""
    import subprocess
    import sys
    import zipfile

    out = tmp_path / "wheel"
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                          str(out), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    wheel = next(out.glob("vss-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    vendor = "vss_core/viewer/vendor/three/"
    for f in ("LICENSE", "build/three.module.js", "build/three.core.js",
              "examples/jsm/controls/OrbitControls.js"):
        assert vendor + f in names
    assert "vss_core/flows/build_corpus.py" in names
    assert not any(n.startswith("flows/") for n in names)
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); "
             "from vss_core.viewer.server import default_three_dir; "
             "import vss_core.flows.build_corpus, vss_core.flows.synthesize; "
             "print(default_three_dir())")
    res = subprocess.run([sys.executable, "-c", probe, str(site)], capture_output=True,
                         text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == str(site / "vss_core" / "viewer" / "vendor" / "three")


def test_missing_system_packages_are_named_not_left_to_apt(tmp_path):
    import os
    import subprocess

    res = subprocess.run(["/bin/bash", str(ROOT / "deploy" / "system-packages"), "--check"],
                         capture_output=True, text=True, env=os.environ | {"PATH": str(tmp_path)})
    assert res.returncode == 1
    assert "vss needs these Debian packages, which are not installed" in res.stderr
    assert "openexr openimageio-tools: independent EXR readers" in res.stderr
    assert "nodejs npm: three.js for the web viewer (npm ci)" in res.stderr
    assert "Install them with: sudo apt-get install" in res.stderr
