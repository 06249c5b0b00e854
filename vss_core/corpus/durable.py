"""Durable file operations of the corpus's writers, each one a named crash point.

Every change a corpus writer (a transaction, its recovery, a publish, garbage
collection) makes to committed files goes through these functions, in an order that
keeps the corpus recoverable wherever the process dies: files written to a temporary
name, flushed and renamed; the directories holding a rename synced where the order of
two renames matters; a file restored by a new hard link, so the journal keeps its copy
until the journal itself goes.

Each function first calls :func:`step` with a label.  Normally that does nothing; a
crash-test harness installs a hook (:func:`set_crash_hook`) that kills the process at
the n-th step, which is how the store's recovery is tested at every point where a
writer or a recovery can die (``tests/test_crash_points.py``,
``bench/bench_crash.py``).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

__all__ = ["step", "set_crash_hook", "fsync_dir", "write_atomic", "replace", "restore_link",
           "unlink", "rmtree", "trash"]

_hook: Callable[[str], None] | None = None


def set_crash_hook(hook: Callable[[str], None] | None):
    """Install ``hook`` (called with each step's label before the step; None removes
    it).  Returns the previous hook.  Only crash tests install one."""
    global _hook
    prev, _hook = _hook, hook
    return prev


def step(label: str) -> None:
    """A point where a writer may die: calls the crash hook, if one is installed."""
    if _hook is not None:
        _hook(label)


def fsync_dir(path) -> None:
    """Make the entries of folder ``path`` (renames, new files) durable."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # file systems that cannot sync a folder (some FUSE mounts)
    finally:
        os.close(fd)


def write_atomic(path, data: bytes, label: str = "write") -> None:
    """Write ``data`` to ``path`` by a flushed temporary file renamed over it."""
    path = Path(path)
    step(f"{label} {path.name}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def replace(src, dst, label: str = "rename") -> None:
    """``os.replace(src, dst)``, made durable."""
    step(f"{label} {Path(src).name}")
    os.replace(src, dst)
    fsync_dir(Path(dst).parent)


def restore_link(saved, dst, label: str = "restore") -> bool:
    """Put the bytes of ``saved`` at ``dst`` and keep ``saved``: a new hard link renamed
    over ``dst`` (a copy where links fail).  Idempotent; returns whether anything
    changed."""
    saved, dst = Path(saved), Path(dst)
    try:
        if os.path.samefile(saved, dst):
            return False
    except FileNotFoundError:
        pass
    step(f"{label} {dst.name}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.restore")
    tmp.unlink(missing_ok=True)
    try:
        os.link(saved, tmp)
    except OSError:
        shutil.copy2(saved, tmp)
    os.replace(tmp, dst)
    return True


def unlink(path, label: str = "unlink") -> None:
    """Remove a file (missing is fine)."""
    step(f"{label} {Path(path).name}")
    Path(path).unlink(missing_ok=True)


def rmtree(path, label: str = "rmtree") -> None:
    """Remove a folder and everything below it (missing is fine)."""
    step(f"{label} {Path(path).name}")
    shutil.rmtree(path, ignore_errors=True)


def trash(path, bin_: Path, label: str = "trash") -> None:
    """Remove folder ``path`` by renaming it to ``bin_`` first (so it never looks
    half-deleted where it was), then deleting ``bin_``."""
    bin_.parent.mkdir(parents=True, exist_ok=True)
    replace(path, bin_, label)
    rmtree(bin_, label)
