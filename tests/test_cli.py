import subprocess
import sys

from coopsim import cli


def test_version_flag(capsys):
    try:
        cli.main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert "coopsim" in capsys.readouterr().out


def test_no_command_prints_help_and_exits_2(capsys):
    assert cli.main([]) == 2
    assert "usage: coopsim" in capsys.readouterr().out


def test_module_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "coopsim", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "usage: coopsim" in out.stdout
