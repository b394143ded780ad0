"""Every ``sagmcs …`` command in the README's code blocks parses with the command line it names
(optional ``[--flag]`` groups included), so the README cannot drift from the flags."""

import re
import shlex
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_commands() -> list[str]:
    text = README.read_text(encoding="utf-8")
    commands = []
    for block in re.findall(r"```(?:bash|sh)?\n(.*?)```", text, re.S):
        lines = block.replace("\\\n", " ").splitlines()       # join continued lines
        commands += [ln.strip() for ln in lines if ln.strip().startswith("sagmcs ")]
    return commands


def argv_of(command: str) -> list[str]:
    command = command.split("  #")[0].split(" # ")[0]          # trailing comments
    command = re.sub(r"\[([^\]]*)\]", r"\1", command)           # [--json] → --json
    return [a for a in shlex.split(command)[1:] if a not in ("…", "&")]


def parser_for(argv: list[str]):
    from services.cli import build_parser        # the one tree of the `sagmcs` console script
    return build_parser(), argv


def test_the_readme_has_commands():
    assert len(readme_commands()) >= 20


@pytest.mark.parametrize("command", readme_commands())
def test_readme_command_parses(command):
    parser, argv = parser_for(argv_of(command))
    try:
        parser.parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"README command does not parse (exit {exc.code}): {command}")
