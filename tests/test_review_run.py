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


def test_draw_links_draws_one_collection_a_kind_with_a_segment_a_link():
    """Each kind's links a_ij >= LINK_MIN (i != j, both states placed) are one LineCollection, a segment
    a link (the blimp's offset by 0.4 m), width 0.4 + 3 a_ij, labelled for the legend."""
    import numpy as np
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from coopsim.review import draw_links

    ids = np.array([3, 5, 8])
    A_ground = np.array([[0.8, 0.2, 0.0], [0.1, 0.9, 0.04], [0.5, 0.0, 0.5]])
    A_air = np.array([[0.6, 0.2, 0.2], [0.0, 0.7, 0.3], [0.0, 0.3, 0.7]])
    xy = {3: (0.0, 0.0), 5: (10.0, 0.0), 8: (0.0, 10.0)}
    fig = Figure()
    ax = fig.subplots()
    draw_links(ax, xy, {"atrv_jr": (ids, A_ground, None), "blimp": (ids, A_air, None)})
    cols = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert [c.get_label() for c in cols] == ["links atrv_jr", "links blimp"]
    g, a = cols
    # ground: 3->5 (0.2), 5->3 (0.1), 8->3 (0.5); 5->8 (0.04) is under LINK_MIN
    assert np.allclose(g.get_linewidths(), [0.4 + 3 * 0.2, 0.4 + 3 * 0.1, 0.4 + 3 * 0.5])
    assert np.allclose(g.get_segments()[2], [[0.0, 10.0], [0.0, 0.0]])
    # air: 3->5, 3->8, 5->8, 8->5, offset by (0.4, 0.4)
    assert len(a.get_segments()) == 4 and np.allclose(a.get_segments()[0], [[0.4, 0.4], [10.4, 0.4]])
    assert sorted(t.get_text() for t in ax.texts) == ["s3", "s5", "s8"]
    # a state with no display position: its links are not drawn
    ax2 = Figure().subplots()
    draw_links(ax2, {3: (0.0, 0.0), 5: (10.0, 0.0)}, {"atrv_jr": (ids, A_ground, None)})
    (g2,) = [c for c in ax2.collections if isinstance(c, LineCollection)]
    assert len(g2.get_segments()) == 2
