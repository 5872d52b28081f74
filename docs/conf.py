"""Sphinx configuration of the lqgbench documentation site.

Build (warnings are errors)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

The user guide is the markdown pages docs/*.md (MyST); the reference is generated from the
docstrings (autodoc, autosummary, numpydoc) and from the command line's argument parser
(sphinx-argparse). Nothing here reaches the network: the build works offline.
"""

from __future__ import annotations

import shutil
import sys
import tomllib
from pathlib import Path

from docutils import nodes
from sphinx import addnodes
from sphinx.transforms.post_transforms import SphinxPostTransform

DOCS = Path(__file__).resolve().parent
REPO = DOCS.parent
# The reference documents this checkout's code, whatever else is installed.
sys.path.insert(0, str(REPO))

_PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]

# -- Project ----------------------------------------------------------------------------------------
project = _PROJECT["name"]
release = _PROJECT["version"]
version = ".".join(release.split(".")[:2])
author = "lqgbench contributors"
copyright = "lqgbench contributors"

# -- General ----------------------------------------------------------------------------------------
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinxarg.ext",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = [
    "_build",  # build output
    "data",  # docs/data/: the results file, not a page
]
# `name` in a docstring links to the object when Sphinx knows it, and is code otherwise.
default_role = "py:obj"

# -- MyST (the user-guide pages) --------------------------------------------------------------------
# Headings get anchors, so the pages' links to a section (`environment.md#3-scoring-...`) resolve.
myst_heading_anchors = 3

# -- autodoc / autosummary / numpydoc ---------------------------------------------------------------
# One generated page per object, written under reference/generated/ at build time (git-ignored).
autosummary_generate = True
autosummary_imported_members = False
autodoc_typehints = "none"  # the signature shows the types; numpydoc's sections describe them
autodoc_member_order = "bysource"
numpydoc_show_class_members = False  # the class template lists the members
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

GENERATED = DOCS / "reference" / "generated"
#: Where a link to a repository file outside docs/ points: ``[project.urls]`` Repository or Source in
#: pyproject.toml (``{url}/tree/main/{path}``); without one the link's text is kept, unlinked.
REPO_URL = _PROJECT.get("urls", {}).get("Repository") or _PROJECT.get("urls", {}).get("Source")


class RepositoryLinks(SphinxPostTransform):
    """Links from a page to a repository path outside docs/ (``[text](../examples/plugin)``).

    Such a path is no page of the site and no file Sphinx copies (a folder), so MyST cannot resolve
    it. Runs before MyST's resolver (priority 10): a link whose target exists in the repository but
    outside docs/ becomes a link into the repository (`REPO_URL`) or, without one, its text alone.
    A link to a path that exists nowhere is left to MyST, which reports it.
    """

    default_priority = 5

    def run(self, **kwargs) -> None:
        for node in list(self.document.findall(addnodes.pending_xref)):
            if node.get("reftype") != "myst" or node.get("refdomain") == "doc":
                continue
            target = node["reftarget"].split("#", 1)[0]
            if not target or "://" in target:
                continue
            doc_dir = (DOCS / self.env.doc2path(node.get("refdoc", self.env.docname), base=False)).parent
            path = (doc_dir / target).resolve()
            if path.is_relative_to(DOCS) or not path.is_relative_to(REPO) or not path.exists():
                continue
            content = node.children[0].deepcopy() if node.children else nodes.literal(text=target)
            if REPO_URL:
                rel = path.relative_to(REPO).as_posix()
                ref = nodes.reference("", "", content, refuri=f"{REPO_URL.rstrip('/')}/tree/main/{rel}")
                node.replace_self(ref)
            else:
                node.replace_self(content)


def _fresh_stubs(app) -> None:
    """Empty reference/generated/ before autosummary writes it, so that no stub outlives its object."""
    shutil.rmtree(GENERATED, ignore_errors=True)


def setup(app) -> None:
    # Priority 400 runs before autosummary's own builder-inited handler (priority 500).
    app.connect("builder-inited", _fresh_stubs, priority=400)
    app.add_post_transform(RepositoryLinks)


# -- HTML -------------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"{project} {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path: list[str] = []
