"""`coopsim review` on a recording made by `coopsim run`: the summary and every plot."""

import re

import pytest

from coopsim import cli


@pytest.mark.slow
def test_review_of_a_real_run(tmp_path, capsys):
    rrd = tmp_path / "run.rrd"
    # 48 s: the 40 s learning phase, then the first map versions (posteriors, links per kind)
    args = ["run", "earthquake", "--seed", "0", "--record", str(rrd), "--time-limit", "48", "--no-progress"]
    assert cli.main(args) == 0
    capsys.readouterr()
    assert cli.main(["review", str(rrd), "--out", str(tmp_path / "review")]) == 0
    out = capsys.readouterr().out
    assert "robots: atrvjr_0, blimp_0" in out
    assert re.search(r"duration: 4[78]\.\d s sim time", out)
    m = re.search(r"victims found: (\d+) of 7", out)
    assert m and int(m.group(1)) >= 1
    assert re.search(r"map: \d+ states at the end", out)
    assert re.search(r"map states over time: 4\d s: \d", out)
    assert "links (atrv_jr)" in out and "links (blimp)" in out
    assert re.search(r"events: .*map_updated \d+", out)
    names = {p.name for p in (tmp_path / "review").iterdir()}
    assert names == {
        "posterior_atrvjr_0.png",
        "posterior_blimp_0.png",
        "n_states.png",
        "victims.png",
        "transitions_atrv_jr.png",
        "headings_atrv_jr.png",
        "transitions_blimp.png",
        "headings_blimp.png",
        "trajectories.png",
    }
    assert all((tmp_path / "review" / n).stat().st_size > 5000 for n in names)
    for n in names:
        assert f"wrote {tmp_path / 'review' / n}" in out
