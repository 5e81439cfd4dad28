"""Every command's help: each option explained with its default, no reST markup; --version.

Reproduces the issue's "reST markup in --help" and options whose default was not
said (``--method`` of calibrate, ``--log-level`` of serve, ...)."""

from __future__ import annotations

import argparse
import re

import pytest

from service.cli import build_parser, main

REST = re.compile(r"``|:(func|class|mod|data|meth|attr):`")


def parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    """Every (sub)command's parser, by its command line."""
    found, todo = [], [("motioncal", build_parser())]
    while todo:
        name, parser = todo.pop()
        found.append((name, parser))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo += [(f"{name} {sub}", p) for sub, p in action.choices.items()]
    return found


@pytest.mark.parametrize(("name", "parser"), parsers(), ids=lambda v: str(v))
def test_every_option_has_help_with_its_default(name: str, parser) -> None:
    assert not REST.search(parser.format_help()), f"{name}: reST markup in its help"
    for action in parser._actions:
        if not action.option_strings or isinstance(
            action, argparse._HelpAction | argparse._VersionAction
        ):
            continue
        flag = action.option_strings[-1]
        assert action.help, f"{name} {flag}: no help text"
        default = action.default
        if default in (None, False, argparse.SUPPRESS):
            continue
        assert "default" in action.help and str(default) in action.help, (
            f"{name} {flag}: the help does not say its default {default!r}"
        )


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert re.fullmatch(r"motioncal \S+\n", capsys.readouterr().out)


def test_calibrate_offers_only_the_methods_it_can_run(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["calibrate", "--method", "target", "--dry-run"])
    assert info.value.code == 2
    assert "invalid choice: 'target'" in capsys.readouterr().err
    (calibrate,) = [p for n, p in parsers() if n == "motioncal calibrate"]
    (method,) = [a for a in calibrate._actions if "--method" in a.option_strings]
    assert set(method.choices) == {"affine", "refine", "stereo", "auto"}
