"""Sphinx extension: the ``hybridsmm-cli`` directive, the ``--help`` of every subcommand.

The help texts come from :func:`hybridsmm.cli.build_parser` itself (``hybridsmm --help``
and ``hybridsmm SUBCOMMAND --help``), so the reference lists exactly the subcommands of
the command line. Each one gets a section with the label ``cli-SUBCOMMAND``.
"""

from __future__ import annotations

import argparse
import os

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

_WIDTH = "88"


def _parsers() -> tuple[argparse.ArgumentParser, dict[str, tuple[str, argparse.ArgumentParser]]]:
    """The top-level parser and ``{name: (one-line help, parser)}`` of each subcommand, in
    the order :func:`~hybridsmm.cli.build_parser` declares them."""
    from hybridsmm.cli import build_parser

    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return parser, {n: (helps.get(n, ""), p) for n, p in action.choices.items()}
    return parser, {}


def _format(parser: argparse.ArgumentParser) -> str:
    """``parser.format_help()`` at ``_WIDTH`` columns (argparse reads ``COLUMNS``)."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = _WIDTH
    try:
        return parser.format_help().rstrip()
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def _literal(text: str) -> list[str]:
    return [".. code-block:: text", ""] + [f"   {line}".rstrip() for line in text.splitlines()]


class CLIHelp(SphinxDirective):
    """``.. hybridsmm-cli::``: a summary table and one section per subcommand."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        from hybridsmm import cli

        parser, subs = _parsers()
        self.env.note_dependency(cli.__file__)  # rebuild the page when the parser changes
        lines = _literal(_format(parser)) + ["", ".. list-table::", "   :header-rows: 1", ""]
        lines += ["   * - subcommand", "     - what it does"]
        for name, (text, _) in subs.items():
            lines += [f"   * - :ref:`hybridsmm {name} <cli-{name}>`", f"     - {text}"]
        lines.append("")
        for name, (_, sub) in subs.items():
            title = f"``hybridsmm {name}``"
            lines += [f".. _cli-{name}:", "", title, "-" * len(title), ""]
            lines += _literal(_format(sub)) + [""]
        node = nodes.section()
        node.document = self.state.document
        nested_parse_with_titles(self.state, StringList(lines, source="hybridsmm-cli"), node)
        return node.children


def setup(app: Sphinx) -> dict:
    """Register the directive."""
    app.add_directive("hybridsmm-cli", CLIHelp)
    return {"version": "1.0", "parallel_read_safe": True, "parallel_write_safe": True}
