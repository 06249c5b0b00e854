"""Where a path really is: the same folder seen through two names (a bind mount, a
symlink the resolved path cannot see through) compared by device and inode.

Used to keep every output (``vss synthesize --out``, ``vss evaluate --out``) out of a
corpus and away from anything that holds a corpus or its report.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["inside", "holds_corpus"]


def _ident(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def inside(path, folder) -> bool:
    """Whether ``path`` is ``folder`` or lies below it, whatever names either goes by.

    Compares the device and inode of ``folder`` with those of ``path`` and each of its
    parents (for a path that does not exist yet, its existing parents).
    """
    target = _ident(Path(folder))
    if target is None:
        return False
    p = Path(os.path.abspath(path))
    for q in [p, *p.parents]:
        if _ident(q) == target:
            return True
    return False


def holds_corpus(path, depth: int = 2) -> str | None:
    """What in ``path`` must never be overwritten: a corpus (at ``path`` or up to
    ``depth`` folders below) or a corpus's report folder.  None if nothing."""
    from .store import is_corpus, report_dir

    path = Path(path)
    if not path.is_dir():
        return None
    if is_corpus(path):
        return f"{path} is a corpus"
    if (path / "build_report.md").is_file() or (
            path.name.endswith(".report") and is_corpus(path.with_name(path.name[:-7]))):
        return f"{path} is a corpus report folder"
    for dirpath, dirnames, _ in os.walk(path):
        level = len(Path(dirpath).relative_to(path).parts)
        if level >= depth:
            dirnames[:] = []
        for d in dirnames:
            sub = Path(dirpath) / d
            if is_corpus(sub) or _ident(report_dir(sub)) == _ident(sub):
                return f"{path} holds the corpus {sub}"
    return None
