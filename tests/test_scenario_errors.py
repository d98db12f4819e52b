"""Malformed scenario files: each raises ScenarioError naming the file, the field and what was expected;
the CLI reports them with exit status 2 and no traceback."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from coopsim import cli, resources
from coopsim.scenario import ScenarioError, load

BAD_DIR = Path(__file__).parent / "data" / "bad_scenarios"
BAD = sorted(BAD_DIR.glob("*.toml"))


def _expectation(path: Path) -> tuple[str, str]:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    m = re.fullmatch(r"# expect: (\S*) :: (.+)", first)
    assert m, f"{path.name}: first line must be '# expect: <field path> :: <message part>'"
    return m.group(1), m.group(2)


def test_there_are_many_distinct_bad_files():
    assert len(BAD) >= 15
    assert len({_expectation(p) for p in BAD}) == len(BAD)


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.stem)
def test_bad_file_raises_scenario_error_naming_file_and_field(path: Path):
    field, phrase = _expectation(path)
    with pytest.raises(ScenarioError) as info:
        load(path)
    err = info.value
    text = str(err)
    assert str(path) in text
    assert phrase in text
    if field:
        # the field path is reported exactly, together with the expected phrase
        assert any(p == field and phrase in msg for p, msg in err.problems), err.problems
        assert f"{field}: " in text
    else:
        # TOML syntax errors carry the line number
        assert re.search(r"line \d+", text)
        assert err.problems[0][1].startswith("invalid TOML")


def test_toml_syntax_error_reports_the_right_line():
    path = BAD_DIR / "01_bad_toml.toml"
    lines = path.read_text(encoding="utf-8").splitlines()
    bad_line = next(i for i, line in enumerate(lines, 1) if line.strip() == "[site")
    with pytest.raises(ScenarioError, match=rf"line {bad_line}\b"):
        load(path)


def test_misspelled_key_gets_a_suggestion_and_the_allowed_keys():
    with pytest.raises(ScenarioError) as info:
        load(BAD_DIR / "02_misspelled_key.toml")
    ((path, msg),) = info.value.problems
    assert path == "robots[0].sensors.laser.beamz"
    assert "did you mean 'beams'?" in msg and "max_range" in msg


def test_several_semantic_problems_are_listed_one_per_field(tmp_path):
    """Cross-field checks (here two robots outside a tiny site) give one (path, message) problem each,
    printed one per line like the type errors, not glued into one line."""
    bad = tmp_path / "tiny.toml"
    bad.write_text(
        'name = "x"\n[site]\nsize = [2, 2]\n[[robots]]\nkind = "atrv_jr"\nstart = {x = 5, y = 5}\n'
        '[[robots]]\nkind = "blimp"\nstart = {x = 50, y = 5}\n[mission]\ntime_limit_s = 10\n'
    )
    with pytest.raises(ScenarioError) as info:
        load(bad)
    assert [path for path, _ in info.value.problems] == ["robots[0].start", "robots[1].start"]
    assert all("outside the site" in msg and ";" not in msg for _, msg in info.value.problems)
    assert str(info.value).splitlines()[0].endswith("tiny.toml: 2 problems:")


def test_missing_file_and_directory_are_told_apart(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="is a directory, not a scenario file"):
        load(tmp_path)


def test_check_command_reads_a_warm_start_map_file(tmp_path, capsys):
    """`scenario check` refuses a warm-start map file that is not a map (load only checks existence),
    and accepts a real one."""
    import numpy as np

    from coopsim.topo.map import TopologicalMap

    text = (
        'name = "x"\n[site]\nsize = [20, 20]\n[[robots]]\nkind = "atrv_jr"\nstart = {x = 5, y = 5}\n'
        '[mission]\ntime_limit_s = 10\nstart = "warm"\nmap_file = "m.topomap"\n'
    )
    (tmp_path / "warm.toml").write_text(text)
    (tmp_path / "m.topomap").write_text("not a map")
    assert cli.main(["scenario", "check", str(tmp_path / "warm.toml")]) == 2
    err = capsys.readouterr().err
    assert "warm.toml: mission.map_file: " in err and "not a coopsim map file" in err
    m = TopologicalMap(["gps.x", "gps.y"])
    m.add_state(means=np.zeros((1, 2)), covariances=np.eye(2)[None])
    m.save(tmp_path / "m.topomap")
    assert cli.main(["scenario", "check", str(tmp_path / "warm.toml")]) == 0
    assert "warm start" in capsys.readouterr().out


def test_check_command_reports_bad_files_and_keeps_going(capsys):
    good = str(resources.scenario_path("earthquake"))
    bad = [str(BAD_DIR / "06_laser_beams.toml"), str(BAD_DIR / "01_bad_toml.toml")]
    rc = cli.main(["scenario", "check", bad[0], good, bad[1], "indoor_lab"])
    out, err = capsys.readouterr()
    assert rc == 2
    ok_lines = out.strip().splitlines()
    assert len(ok_lines) == 2 and ok_lines[0].startswith(good) and ok_lines[1].startswith("indoor_lab: ok")
    assert "2 robots" in ok_lines[0] and "7 victims" in ok_lines[0] and "100 x 80 m" in ok_lines[0]
    assert "600 s" in ok_lines[0]
    assert f"{bad[0]}: robots[1].sensors.laser.beams: Input should be 181 or 361" in err
    assert bad[1] in err and "invalid TOML" in err
    assert "Traceback" not in err


def test_check_all_shipped_succeeds_one_line_each(capsys):
    files = [str(p) for p in resources.shipped_scenarios()]
    assert cli.main(["scenario", "check", *files]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(files)
    assert all(": ok, " in line for line in lines)


def test_list_command_shows_names_and_descriptions(capsys):
    assert cli.main(["scenario", "list"]) == 0
    out = capsys.readouterr().out
    for p in resources.shipped_scenarios():
        sc = load(p)
        assert any(line.startswith(p.stem) and sc.description in line for line in out.splitlines())


def test_cli_process_exits_2_without_traceback_on_every_bad_file():
    proc = subprocess.run(
        [sys.executable, "-m", "coopsim", "scenario", "check", *map(str, BAD)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    for path in BAD:
        field, phrase = _expectation(path)
        assert f"{path}: " in proc.stderr
        assert phrase in proc.stderr
    assert proc.stderr.count("coopsim: error: ") == len(BAD)


def test_help_lists_the_scenario_command():
    proc = subprocess.run([sys.executable, "-m", "coopsim", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "scenario" in proc.stdout
    proc = subprocess.run(
        [sys.executable, "-m", "coopsim", "scenario", "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0
    assert all(word in proc.stdout for word in ("list", "check", "schema"))
