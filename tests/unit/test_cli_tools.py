"""The studies' and the build's own tools are ``dmservo`` subcommands, each with its own options."""
from __future__ import annotations

import pytest

from dmservo import cli


@pytest.mark.parametrize("name", sorted(cli.TOOLS))
def test_each_tool_is_a_subcommand_with_its_own_help(name, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main([name, "--help"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: dmservo {name} ")


def test_the_tools_are_listed_in_the_commands_help(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in cli.TOOLS)


def test_a_tool_gets_its_arguments(tmp_path, capsys):
    missing = tmp_path / "none.parquet"
    assert cli.main(["claim-shares", str(missing)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("dmservo claim-shares: error: ") and str(missing) in err and "Traceback" not in err
