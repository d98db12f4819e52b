import subprocess
import sys

import pytest

from coopsim import __version__, cli


def test_version_flag(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"coopsim {__version__}"


def test_no_command_prints_usage_on_stderr_and_exits_2(capsys):
    assert cli.main([]) == 2
    out = capsys.readouterr()
    assert "usage: coopsim" in out.err and "a command is required" in out.err
    assert out.out == ""


def test_no_pybullet_banner_and_no_progress_bar_in_a_pipe(tmp_path):
    """`coopsim run ... | cat`: stdout and stderr are pipes — no "pybullet build time" banner, no tqdm bar
    (it is off without a terminal), only the run's own lines."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "coopsim",
            "run",
            "indoor_lab",
            "--time-limit",
            "2",
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert "build time" not in out.stdout + out.stderr
    assert "tick/s" not in out.stderr and "it/s" not in out.stderr and "%|" not in out.stderr
    assert "report:" in out.stdout or "victims" in out.stdout


def test_module_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "coopsim", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "usage: coopsim" in out.stdout


def test_log_options_before_or_after_the_command(capsys, monkeypatch):
    """-v/-q work on either side of the subcommand; one given before is not reset by the subcommand."""
    seen = []
    monkeypatch.setattr(cli, "_setup_logging", lambda verbose, quiet: seen.append((verbose, quiet)))
    for argv in (
        ["scenario", "check", "earthquake"],
        ["-v", "scenario", "check", "earthquake"],
        ["scenario", "check", "earthquake", "-v"],
        ["-q", "scenario", "check", "earthquake"],
        ["run", "--help"],
    ):
        try:
            cli.main(argv)
        except SystemExit:
            pass
    assert seen == [(0, False), (1, False), (1, False), (0, True)]
    assert "-v, --verbose" in capsys.readouterr().out  # in `coopsim run --help`


def test_os_error_is_exit_2_without_traceback(tmp_path, capsys, monkeypatch):
    """An OSError on a path the user gave (here: a file in a folder that does not exist) is exit 2."""
    missing = tmp_path / "missing" / "x"
    parser = cli.build_parser()
    args = parser.parse_args(["scenario", "list"])
    args.func = lambda a: missing.read_text()
    monkeypatch.setattr(parser, "parse_args", lambda argv: args)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    assert cli.main(["scenario", "list"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("coopsim: error: ") and str(missing) in err
    assert "Traceback" not in err


def test_run_bad_inputs_exit_2_with_a_message(tmp_path, capsys):
    """`coopsim run` argument errors found by QA: each is exit 2 with a message naming what is wrong."""
    (tmp_path / "file").write_text("x")
    cases = [
        (["--seed", "-1"], "seed must be an integer in [0, 2**63), got -1"),
        (["--record", str(tmp_path / "file" / "r.rrd")], f"{tmp_path / 'file' / 'r.rrd'}: cannot write"),
        (["--set", "nosuch=1"], "nosuch: unknown key"),
    ]
    for extra, msg in cases:
        argv = ["run", "indoor_lab", "--time-limit", "0.5", "--no-progress", "--out", str(tmp_path / "o")]
        assert cli.main(argv + extra) == 2, extra
        err = capsys.readouterr().err
        assert msg in err, (extra, err)
    assert cli.main(["run", str(tmp_path), "--no-progress"]) == 2
    assert "is a directory, not a scenario file" in capsys.readouterr().err
