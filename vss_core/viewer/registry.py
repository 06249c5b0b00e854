"""Which viewers are running: one small JSON file per running ``vss view``.

A viewer writes ``<registry>/<pid>-<port>.json`` (``url``, ``pid``, ``kind``, ``target``
-- the synthesis folder or corpus it serves, resolved -- and a random ``token``) when it
starts and removes it when it stops.  A file left by a viewer that was killed is found
stale and removed by the next reader: a viewer counts as running only while its
process exists *and* its ``/api/health`` answers with the same token (a recycled pid
or port cannot pass for it).  The ``synthesize`` flow uses :func:`viewer_url` to link
its artifact to a viewer already showing the output folder.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from urllib.error import URLError
from urllib.request import urlopen

__all__ = ["default_registry", "register", "unregister", "live_viewers", "viewer_url"]


def default_registry() -> Path:
    """``~/.cache/vss/viewers`` (the per-user default of the CLI and the flows)."""
    return Path.home() / ".cache" / "vss" / "viewers"


def register(registry, *, url: str, kind: str, target, token: str) -> Path:
    """Record a running viewer of this process; returns the file written (atomically)."""
    registry = Path(registry)
    registry.mkdir(parents=True, exist_ok=True)
    port = url.rstrip("/").rsplit(":", 1)[-1]
    path = registry / f"{os.getpid()}-{port}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"url": url, "pid": os.getpid(), "kind": kind,
                               "target": str(Path(target).resolve()), "token": token}))
    os.replace(tmp, path)
    return path


def unregister(path) -> None:
    """Remove a viewer's record (missing is fine)."""
    Path(path).unlink(missing_ok=True)


def _pid_alive(pid) -> bool:
    import psutil

    return not isinstance(pid, bool) and isinstance(pid, int) and pid > 0 and \
        psutil.pid_exists(pid)


def _answers(rec: dict, timeout: float) -> bool:
    url = str(rec.get("url", ""))
    if not url.startswith(("http://127.", "http://localhost", "http://[::1]")):
        return False  # only viewers on this machine are asked
    try:
        with urlopen(url.rstrip("/") + "/api/health", timeout=timeout) as resp:
            health = json.loads(resp.read())
    except (URLError, OSError, ValueError):
        return False
    return health.get("token") == rec.get("token") and health.get("pid") == rec.get("pid")


def live_viewers(registry, timeout: float = 1.0) -> list[dict]:
    """Records of the viewers running now; stale records are removed.

    Parameters
    ----------
    registry : path-like
        Folder of the records (missing: none).
    timeout : float
        Seconds to wait for each viewer's health answer.

    Returns
    -------
    list of dict
        ``url``, ``pid``, ``kind``, ``target``, ``token``.
    """
    registry = Path(registry)
    if not registry.is_dir():
        return []
    out = []
    for path in sorted(registry.glob("*.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError):
            rec = None
        if isinstance(rec, dict) and _pid_alive(rec.get("pid")) and _answers(rec, timeout):
            out.append(rec)
        elif not isinstance(rec, dict) or not _pid_alive(rec.get("pid")):
            unregister(path)  # dead (or unreadable): a leftover of a killed viewer
    return out


def viewer_url(registry, target, timeout: float = 1.0) -> str | None:
    """URL of a running viewer that serves ``target`` (a synthesis folder), or None."""
    want = str(Path(target).resolve())
    for rec in live_viewers(registry, timeout):
        if rec.get("target") == want:
            return str(rec["url"])
    return None
