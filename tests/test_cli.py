"""The command line's own flags."""
from importlib.metadata import version

import pytest

from fgslam.cli import main


def test_version_prints_the_installed_distribution(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"fgslam {version('fgslam')}"
