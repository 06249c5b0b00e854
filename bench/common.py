"""What the benchmarks share: one harness, so that each benchmark is its measurement.

:class:`Bench` is a benchmark script's plumbing: its options (``--out``, ``--parts``,
``--workdir``, ``--baseline``, ``--quick`` and its own), its results file (read, the
parts run this time replaced, every other part's rows kept, written atomically with
the commit, date and machine that produced each part), the loop over its parts and a
printed table::

    bench = Bench(__doc__, "build.json", parts="scale,pca", workdir="/tmp/vss-bench",
                  quick={"sizes": "200", "parts": "scale"})
    bench.add("--sizes", default="2000,18000")
    args = bench.parse()
    bench.run_parts({"scale": lambda: part_scale(args.workdir, bench.results, ...),
                     "pca": lambda: part_pca(args.workdir, bench.results)})

Whole-process figures (peak RSS above all) need a process of their own: a benchmark
calls :func:`child` with ``"module:function"`` (a module of ``bench/``) and arguments;
this file, run as a script, imports that function, calls it, and prints its result
(a dict) with the process's peak RSS as one ``RESULT {...}`` line, which
:func:`child` parses.  :func:`run_vss` times a whole ``vss`` process, and
:func:`baseline_info` checks that another checkout's processes run its own code.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["Bench", "child", "timed_child", "baseline_info", "checkout_commit", "run_vss",
           "run_vss_output", "vss_command", "print_table", "provenance", "BENCH_DIR",
           "RESULTS_DIR"]

BENCH_DIR = Path(__file__).resolve().parent
RESULTS_DIR = BENCH_DIR / "results"
_TAG = "RESULT "


class Bench:
    """One benchmark script's options, results file and parts.

    Parameters
    ----------
    doc : str
        The script's docstring; its first paragraph is the ``--help`` description.
    results : str
        The results file's name in ``bench/results/`` (the default of ``--out``).
    parts : str, optional
        The parts run by default, comma-separated: adds ``--parts``.
    workdir : path-like, optional
        Default of ``--workdir`` (created by :meth:`parse`): where corpora and scratch
        files go, never in git.
    baseline : str, optional
        Adds ``--baseline CHECKOUT`` (another vss checkout), with this help text.
    quick : dict, optional
        Adds ``--quick``: these option defaults (``dest`` -> value) replace the usual
        ones, for a run small enough to check the script end to end (options given on
        the command line still win); its results go to ``$TMPDIR/quick-<results>``
        unless ``--out`` says where.
    indent : int
        Indentation of the JSON written.
    keep : bool
        Read the existing results file, so that the parts not run this time keep their
        rows (False: every run writes the file afresh).
    stamp : bool
        Record the run's :func:`provenance` (``commit``, ``date``, ``machine``) at the
        top of the results.  False for files keyed by run rather than by part (their
        scripts stamp each entry); :meth:`run_parts` records it per part in either case.
    """

    def __init__(self, doc: str, results: str, *, parts: str | None = None,
                 workdir: str | Path | None = None, baseline: str | None = None,
                 quick: dict | None = None, indent: int = 2, keep: bool = True,
                 stamp: bool = True):
        self.parser = argparse.ArgumentParser(
            description=" ".join((doc or "").strip().split("\n\n")[0].split()),
            formatter_class=argparse.RawDescriptionHelpFormatter)
        self.parser.add_argument("--out", "--results", dest="out", type=Path,
                                 default=RESULTS_DIR / results,
                                 help="results JSON (default: %(default)s)")
        if parts is not None:
            self.parser.add_argument("--parts", default=parts,
                                     help="comma-separated (default: %(default)s)")
        if workdir is not None:
            self.parser.add_argument("--workdir", type=Path, default=Path(workdir),
                                     help="scratch folder (default: %(default)s)")
        if baseline is not None:
            self.parser.add_argument("--baseline", type=Path, default=None, help=baseline)
        self.quick = quick
        if quick is not None:
            self.parser.add_argument("--quick", action="store_true", help="a small run "
                                     "that checks the script end to end: "
                                     + ", ".join(f"{k}={v}" for k, v in quick.items()))
        self.indent, self.keep, self.stamp, self._name = indent, keep, stamp, results
        self.args: argparse.Namespace | None = None
        self.results: dict = {}
        self._provenance: dict | None = None

    def add(self, *args, **kwargs) -> Bench:
        """An option of this script (:meth:`argparse.ArgumentParser.add_argument`)."""
        self.parser.add_argument(*args, **kwargs)
        return self

    def parse(self, argv: list[str] | None = None) -> argparse.Namespace:
        """Parse the command line, create the work folder and read the results so far."""
        args = self.parser.parse_args(argv)
        if self.quick is not None and args.quick:  # never over the real results
            self.parser.set_defaults(out=Path(tempfile.gettempdir()) / f"quick-{self._name}",
                                     **self.quick)
            args = self.parser.parse_args(argv)
        if getattr(args, "workdir", None) is not None:
            args.workdir.mkdir(parents=True, exist_ok=True)
        self.args = args
        self.results = self.load() if self.keep else {}
        return args

    @property
    def out(self) -> Path:
        """The results file."""
        return self.args.out

    @property
    def parts(self) -> list[str]:
        """The parts asked for, in order."""
        return [p for p in self.args.parts.split(",") if p]

    def load(self) -> dict:
        """The results file's contents ({} when there is none yet)."""
        return json.loads(self.out.read_text()) if self.out.exists() else {}

    def provenance(self) -> dict:
        """This run's :func:`provenance` (the same for every part of the run)."""
        if self._provenance is None:
            self._provenance = provenance()
        return self._provenance

    def save(self, results: dict | None = None) -> Path:
        """Write ``results`` (default: :attr:`results`) to the results file, atomically,
        stamped (``stamp``) with this run's provenance."""
        res = self.results if results is None else results
        if self.stamp:
            res.update(self.provenance())
            res.pop("_committed_in", None)  # git's record for a file that had none: now it has
        self.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.out.with_name(f".{self.out.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(res, indent=self.indent) + "\n")
        tmp.replace(self.out)
        return self.out

    def run_parts(self, parts: dict[str, Callable[[], object]], into: dict | None = None,
                  show: bool = False) -> dict:
        """Run the parts asked for (``--parts``), each by its function in ``parts``, in
        the order asked; the results are written after each part.  A function's return
        value, unless None, becomes the part's entry of ``into`` (default: the results;
        an entry of them for a file keyed by run); a function may instead fill it
        itself.  ``into["provenance"][part]`` records the run that made each part;
        ``show``: print each part's value as JSON.

        Raises
        ------
        SystemExit
            A part this script does not have.
        """
        into = self.results if into is None else into
        unknown = [p for p in self.parts if p not in parts]
        if unknown:
            raise SystemExit(f"unknown part(s) {unknown}; expected some of {list(parts)}")
        for part in self.parts:
            print(f"== {part}", flush=True)
            value = parts[part]()
            if value is not None:
                into[part] = value
                if show:
                    print(json.dumps(value, indent=1), flush=True)
            into.setdefault("provenance", {})[part] = self.provenance()
            self.save()
        print(f"results: {self.out}")
        return self.results


def provenance() -> dict:
    """``{"commit", "date", "machine"}`` of a run now: this checkout's commit (as
    :func:`checkout_commit` gives it; "" outside git), the local time and the machine."""
    try:
        commit = checkout_commit(BENCH_DIR.parent)
    except (RuntimeError, OSError):
        commit = ""
    return {"commit": commit, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores"}


def print_table(head: list[str], rows: list[list]) -> None:
    """Print ``rows`` under ``head`` as aligned columns (numbers right-aligned)."""
    cells = [[c if isinstance(c, str) else f"{c:,.1f}" if isinstance(c, float) else str(c)
              for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(head)]
    num = [all(not isinstance(r[i], str) for r in rows) for i in range(len(head))]
    for r in [head, *cells]:
        print("  ".join(c.rjust(w) if n else c.ljust(w) for c, w, n in zip(r, widths, num)))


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


def timed_child(target: str, *args, env: dict | None = None) -> tuple[dict, float, float]:
    """:func:`child`, timed from outside: ``(result, wall seconds, CPU seconds)``, the CPU
    seconds being this process's and its finished children's (user + system) while the
    child ran: the whole process's work, imports included."""
    import resource

    def cpu() -> float:
        me, kids = (resource.getrusage(resource.RUSAGE_SELF),
                    resource.getrusage(resource.RUSAGE_CHILDREN))
        return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime

    c0, t0 = cpu(), time.perf_counter()
    res = child(target, *args, env=env)
    return res, time.perf_counter() - t0, cpu() - c0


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
    return run_vss_output(args, checkout)[0]


def run_vss_output(args: list[str], checkout: Path | None = None) -> tuple[float, str]:
    """:func:`run_vss`, with what the process printed: ``(wall seconds, stdout)``."""
    cmd, env, cwd = vss_command(args, checkout)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    dt = time.perf_counter() - t0
    if res.returncode:
        raise RuntimeError(f"vss {' '.join(args)} failed:\n{res.stdout[-2000:]}"
                           f"{res.stderr[-2000:]}")
    return dt, res.stdout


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
