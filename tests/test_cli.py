"""The command line: one parser with every subcommand, one-line library errors."""

from __future__ import annotations

import argparse

import pytest

from hybridsmm import cli
from hybridsmm.exceptions import UnknownNameError

SUBCOMMANDS = ["systems", "generalization", "swingup", "table1", "sweep", "report"]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_build_parser_has_every_subcommand_without_main():
    subs = _subparsers(cli.build_parser())
    assert list(subs) == SUBCOMMANDS
    for name, p in subs.items():
        assert p.get_default("func") is not None, name
    # two builds are independent (no state shared between parsers)
    assert _subparsers(cli.build_parser())["sweep"] is not subs["sweep"]


def test_library_error_prints_one_line_and_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    assert cli.main(["sweep", "no_such_study", "--results", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hybridsmm: error: study 'no_such_study'")
    assert "UnknownNameError" in err and "Traceback" not in err
    with pytest.raises(UnknownNameError, match="presets"):
        cli.main(["--debug", "sweep", "no_such_study"])
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    with pytest.raises(UnknownNameError):
        cli.main(["sweep", "no_such_study"])
    monkeypatch.setenv(cli.DEBUG_ENV, "0")
    assert cli.main(["sweep", "no_such_study"]) == 1


def test_usage_errors_exit_through_argparse():
    with pytest.raises(SystemExit) as info:
        cli.main(["swingup", "--system", "nonsense"])
    assert info.value.code == 2
