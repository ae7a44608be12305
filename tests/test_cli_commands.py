"""Every `aquawam` sub-command builds its parser and prints its help: a renamed helper that one
command's arguments import (the demo's, once) breaks that command before it runs."""

from __future__ import annotations

import pytest

from aquawam_edge.cli import SUBCOMMANDS, main


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_every_subcommand_prints_its_help(name, capsys):
    pytest.importorskip("torch")  # the train / export / collect extras
    with pytest.raises(SystemExit) as exit_:
        main([name, "--help"])
    assert exit_.value.code == 0 and f"aquawam {name}" in capsys.readouterr().out
