"""Sphinx configuration for hybridsmm.

Build (warnings are errors, as in CI)::

    sphinx-build -W -n --keep-going -b html docs docs/_build/html

The gallery (sphinx-gallery) does not run the examples: each page shows the committed
outputs of a full-size run (``docs/results/examples/NAME/``, regenerated with the command on
the page), and CI runs every example's ``--quick`` smoke path in the test suite
(``tests/test_control_examples.py``). A full-size run takes minutes to an hour on two cores,
too long for each docs build, and a quick run is a smoke test, not a result.
"""

import contextlib
import io
import os
import sys

from sphinx.pycode import ModuleAnalyzer

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.abspath(os.path.join(HERE, "..")))

project = "hybridsmm"
author = "hybridsmm developers"
copyright = "2026, hybridsmm developers"
release = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",
    "sphinxarg.ext",
    "myst_parser",  # the study's Markdown tables (docs/results/fig2/*.md) on the results page
]

# autodoc: members in __all__ order, documented members only; type hints in the text
autodoc_default_options = {"members": True, "show-inheritance": True, "member-order": "bysource"}
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented_params"
autodoc_class_signature = "mixed"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True  # "Attributes:" as fields: no duplicates of documented properties
nitpicky = True  # every cross-reference must resolve (CI builds with -W -n)
# The build is offline (no intersphinx inventories), so references to other projects' types
# in signatures (torch.Tensor, numpy.ndarray, pathlib.Path, ...) have no target: they stay
# plain text. Every reference to a hybridsmm name must resolve.
nitpick_ignore_regex = [
    (
        r"py:.*",
        r"(torch|nn|numpy|scipy|pin|pinocchio|yourdfpy|collections|pathlib|os|enum|types"
        r"|argparse|concurrent|typing|abc|matplotlib)(\..*)?",
    ),
]

# gallery: sphinx-gallery renders examples/*.py (docstring, code, downloadable script and
# notebook) without executing them (filename_pattern matches no file); the figure and the
# printed numbers on each page are the committed outputs of a full-size run, and the
# thumbnail is that figure (``# sphinx_gallery_thumbnail_path`` in the example).
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "generated/gallery",
    "filename_pattern": r"^$",
    "remove_config_comments": True,
    "download_all_examples": False,
    "show_memory": False,
    "show_signature": False,
}

# command line: sphinx-argparse reads hybridsmm.cli.build_parser. build_parser() registers the
# experiment subcommands only once main() has loaded their modules, so load them first.
import hybridsmm.cli  # noqa: E402

with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
    hybridsmm.cli.main(["--help"])

# maths: MathJax 3 served from _static (docs/_static/mathjax), no CDN
mathjax_path = "mathjax/tex-chtml.js"

# typographic quotes and ellipses, but no dashes: "--variant" in the command-line help
# and in prose stays two hyphens (an en dash cannot be pasted into a shell)
smartquotes_action = "qe"

html_theme = "furo"
html_title = "hybridsmm"
html_static_path = ["_static"]
html_css_files = ["hybridsmm.css"]
exclude_patterns = ["_build", "results/**/*.txt", "results/**/*.md"]
# myst.header: the results page includes fragments of the report's summary.md, which
# begin at its per-system headings (level 3); they nest under the page's own sections
suppress_warnings = ["autosummary.import_cycle", "myst.header"]


# autodoc hooks (Sphinx events) for three things plain autodoc renders wrongly here; every
# other piece of the API pages is autodoc + napoleon as configured above.
def _skip_bare_forward(app, what, name, obj, skip, options):
    """Leave out a ``forward`` without a docstring of its own (it would show the generic
    text of ``torch.nn.Module.forward``; each class documents its call)."""
    if what == "class" and name == "forward" and obj.__doc__ is None:
        return True
    return None


def _public_bases(app, name, obj, options, bases):
    """Show a private base (``_Substepped``, ``_Tracking``) as its own bases."""
    k = 0
    while k < len(bases):
        if getattr(bases[k], "__name__", "").startswith("_"):
            bases[k : k + 1] = [b for b in bases[k].__bases__ if b not in bases]
        else:
            k += 1


def _reexported_constant_doc(app, what, name, obj, options, lines):
    """A constant documented under a re-exported name (``hybridsmm.testing.BATCH_SHAPES``)
    gets the ``#:`` comment of the module below that defines it. autodoc reads a comment
    only in the module the directive names (an import carries none) and otherwise shows
    the docstring of the value's type (``tuple``, ``int``)."""
    package, attr = name.rpartition(".")[::2]
    if what != "data" or ("", attr) in ModuleAnalyzer.for_module(package).find_attr_docs():
        return
    for modname in sorted(m for m in sys.modules if m.startswith(package + ".")):
        if getattr(sys.modules[modname], attr, None) is obj:
            comment = ModuleAnalyzer.for_module(modname).find_attr_docs().get(("", attr))
            if comment:
                lines[:] = list(comment)
                return


def setup(app):
    """Connect the autodoc hooks."""
    app.connect("autodoc-skip-member", _skip_bare_forward)
    app.connect("autodoc-process-bases", _public_bases)
    # before napoleon (priority 500), which then renders the comment like any other
    app.connect("autodoc-process-docstring", _reexported_constant_doc, priority=400)
