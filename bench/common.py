"""What the benchmarks share: running a measured function in a fresh process.

Whole-process figures (peak RSS above all) need a process of their own: a benchmark
calls :func:`child` with ``"module:function"`` (a module of ``bench/``) and arguments;
this file, run as a script, imports that function, calls it, and prints its result
(a dict) with the process's peak RSS as one ``RESULT {...}`` line, which
:func:`child` parses.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["child", "baseline_info", "checkout_commit", "run_vss", "BENCH_DIR"]

BENCH_DIR = Path(__file__).resolve().parent
_TAG = "RESULT "


def child(target: str, *args, env: dict | None = None) -> dict:
    """Run ``target`` (``"bench_build:child_build"``) with ``args`` in a fresh process.

    Parameters
    ----------
    target : str
        ``module:function`` of a module in ``bench/``; the function takes the
        arguments as strings and returns a JSON-serialisable dict.
    *args
        Passed as strings.
    env : dict, optional
        Extra environment variables of the child.

    Returns
    -------
    dict
        The function's result plus ``peak_rss_mib`` of the child process.

    Raises
    ------
    RuntimeError
        The child failed (the end of its stderr is in the message).
    """
    res = subprocess.run([sys.executable, str(Path(__file__).resolve()), target,
                          *map(str, args)], capture_output=True, text=True,
                         env=None if env is None else os.environ | env)
    if res.returncode:
        raise RuntimeError(f"{target} failed:\n{res.stderr[-3000:]}")
    line = [ln for ln in res.stdout.splitlines() if ln.startswith(_TAG)][-1]
    return json.loads(line[len(_TAG):])


def baseline_info(checkout: Path) -> dict:
    """Where another checkout's code is, checked: ``{"checkout", "commit"}``.

    A baseline runs with ``PYTHONPATH=checkout``; this makes sure such a process
    imports that checkout's ``vss_core`` (not this one's, from an editable install or
    the working directory) before anything is timed.

    Raises
    ------
    RuntimeError
        Its processes would import ``vss_core`` from somewhere else.
    """
    checkout = Path(checkout).resolve()
    where = subprocess.run([sys.executable, "-P", "-c", "import vss_core; print(vss_core.__file__)"],
                           capture_output=True, text=True, cwd=str(checkout),
                           env={**os.environ, "PYTHONPATH": str(checkout)}).stdout.strip()
    if not where or not Path(where).resolve().is_relative_to(checkout):
        raise RuntimeError(f"baseline {checkout}: its runs would import {where or 'nothing'}")
    return {"checkout": str(checkout), "commit": checkout_commit(checkout)}


def vss_command(args: list[str], checkout: Path | None = None):
    """``(cmd, env, cwd)`` of ``vss ARGS`` for :class:`subprocess.Popen`: this
    checkout's ``vss`` script, or (``checkout``) another checkout's code run with this
    interpreter and its packages, with ``PYTHONPATH`` and cwd there and ``-P``, so that
    it cannot import this checkout's ``vss_core`` (check it with :func:`baseline_info`)."""
    if checkout is None:
        return [str(Path(sys.executable).parent / "vss"), *args], None, None
    return ([sys.executable, "-P", "-c", "from vss_core.cli import main; main()", *args],
            {**os.environ, "PYTHONPATH": str(checkout)}, str(checkout))


def run_vss(args: list[str], checkout: Path | None = None) -> float:
    """Wall seconds of one whole ``vss ARGS`` process, as a user runs it (the code of
    ``checkout`` when given: another vss checkout, run with this interpreter and its
    packages, with ``PYTHONPATH`` and cwd there and ``-P``, so that it cannot import
    this checkout's ``vss_core``; check it with :func:`baseline_info` first).

    Raises
    ------
    RuntimeError
        The process failed (the end of its output is in the message).
    """
    cmd, env, cwd = vss_command(args, checkout)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    dt = time.perf_counter() - t0
    if res.returncode:
        raise RuntimeError(f"vss {' '.join(args)} failed:\n{res.stdout[-2000:]}"
                           f"{res.stderr[-2000:]}")
    return dt


def checkout_commit(checkout: Path) -> str:
    """``"<short hash> <subject>"`` of a checkout's HEAD, with ``" (+ uncommitted
    changes)"`` when its tracked files differ from it.

    Raises
    ------
    RuntimeError
        ``checkout`` is not a git checkout (git failed).
    """
    def git(*args):
        r = subprocess.run(["git", "-C", str(checkout), *args], capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(f"{checkout}: git {' '.join(args)} failed: {r.stderr.strip()}")
        return r.stdout.strip()

    head = git("log", "-1", "--format=%h %s")
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return head + (" (+ uncommitted changes)" if dirty else "")


def _main(argv: list[str]) -> None:
    module, _, name = argv[0].partition(":")
    sys.path.insert(0, str(BENCH_DIR))
    out = getattr(importlib.import_module(module), name)(*argv[1:])
    from vss_core.compute import peak_rss_mib  # after the call: it must not time imports

    print(_TAG + json.dumps(out | {"peak_rss_mib": peak_rss_mib()}), flush=True)


if __name__ == "__main__":
    _main(sys.argv[1:])
