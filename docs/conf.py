"""Sphinx configuration of the flexarm-gym documentation site.

Sphinx with MyST-Parser and the furo theme, as Gymnasium's own documentation is built: the
guides stay Markdown (readable on GitHub and in an editor, and the same dialect as the README),
while Sphinx's autodoc and napoleon (Google-style docstrings) render the API reference and the
Flexarm-v0 env page from the docstrings, so the reference cannot drift from the code. Built by
``bash scripts/docs.sh`` into ``docs/_build/html``, with warnings as errors.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = "flexarm-gym"
author = "the flexarm-gym developers"
copyright = "2026, the flexarm-gym developers"  # noqa: A001  (Sphinx's setting name)
release = "0.1.0"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.autosummary",
]
source_suffix = {".md": "markdown"}
# docs/results/*.md but index.md are generated tables (none starts with "i"), included by
# the pages that show them.
exclude_patterns = ["_build", "results/[!i]*.md"]
html_theme = "furo"
html_title = "flexarm-gym"
html_static_path = ["_static"]

# Anchors for the guides' headings, so "guide.md#a-section" links resolve (and are checked).
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
# No typographic dashes and quotes: the pages name command-line options (--out) outside code
# spans too, and an en dash there cannot be pasted into a shell.
smartquotes = False

napoleon_google_docstring = True
napoleon_numpy_docstring = False
# A NamedTuple's "Attributes:" as fields of its class: autodoc documents the tuple's fields as
# attributes already, and two descriptions of one name would be a duplicate-object warning.
napoleon_use_ivar = True
# Members defined in each module, not the names its __all__ re-exports (documented at home).
autodoc_default_options = {"ignore-module-all": True}
# Short attribute names (q, qd) that several classes share resolve to more than one target;
# Sphinx links the first, which is what a reader wants, so that ambiguity is not an error.
suppress_warnings = ["ref.python"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autosummary_generate = False
# torch and stable-baselines3 are optional (the rl extra): the API pages import without them.
autodoc_mock_imports: list[str] = []

# FlexarmEnv's docstring is sectioned in Gymnasium's style ("## Action space", ...), which
# reST reads as plain paragraphs; render those lines as rubrics on the env page.
_MARKDOWN_HEADING = re.compile(r"^(\s*)## (.+)$")


def _plain_text(segment: str) -> str:
    """Escape what the docstrings mean as plain text but reST reads as markup.

    They write absolute values and norms as |r| and |e|^2, which reST takes for substitution
    references, and star-args as (N, *shape), which it takes for the start of emphasis.
    """
    return re.sub(r"([(,] )?\*(?=[A-Za-z_])(?![^*\n]*\*)", r"\1\\*", segment.replace("|", "\\|"))


def _docstring_to_rest(app, what, name, obj, options, lines):  # noqa: ANN001
    for i, line in enumerate(lines):
        match = _MARKDOWN_HEADING.match(line)
        if match:
            lines[i] = f"{match.group(1)}.. rubric:: {match.group(2)}"
    # Only outside ``literals`` (which may span lines): the even pieces of the split.
    pieces = "\n".join(lines).split("``")
    text = "``".join(p if k % 2 else _plain_text(p) for k, p in enumerate(pieces))
    lines[:] = text.split("\n")


def setup(app):  # noqa: ANN001, D103
    app.connect("autodoc-process-docstring", _docstring_to_rest)
