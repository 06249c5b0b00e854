"""Sphinx configuration of the vss documentation (``make docs``; warnings are errors)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = "vss"
author = "the vss developers"
copyright = "2026, the vss developers"
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.autosummary", "numpydoc",
              "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
html_theme = "furo"
html_title = "vss — visual speech synthesis from 3D video"
autosummary_generate = True
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks = set()
nitpicky = False
suppress_warnings = ["myst.header", "myst.xref_missing"]


def _api_pages() -> None:
    """One page per module of ``vss_core`` (``api/generated/<module>.md``, written at
    build time) and the grouped index ``api/index.md`` that lists them."""
    out_dir = Path(__file__).parent / "api" / "generated"
    out_dir.mkdir(parents=True, exist_ok=True)
    groups: dict[str, list[str]] = {}
    for p in sorted((ROOT / "vss_core").rglob("*.py")):
        parts = p.relative_to(ROOT).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        name = ".".join(parts)
        sub = len(parts) > 2 or (len(parts) == 2 and (ROOT / Path(*parts)).is_dir())
        groups.setdefault(parts[1] if sub else "vss_core", []).append(name)
        page = out_dir / f"{name}.md"
        text = f"# `{name}`\n\n```{{eval-rst}}\n.. automodule:: {name}\n   :members:\n```\n"
        if not page.exists() or page.read_text() != text:
            page.write_text(text)
    lines = ["# API reference", "",
             "Generated from the numpydoc docstrings of every module of `vss_core`, grouped",
             "by the stage of the dataflow each subpackage is named after (one concept per",
             "module).", ""]
    for group in sorted(groups):
        lines += [f"## {group}", "", "```{toctree}", ":maxdepth: 1", ""]
        lines += [f"generated/{m}" for m in groups[group]] + ["```", ""]
    index = Path(__file__).parent / "api" / "index.md"
    text = "\n".join(lines)
    if not index.exists() or index.read_text() != text:
        index.write_text(text)


_api_pages()
exclude_patterns = ["_build"]
