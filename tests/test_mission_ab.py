"""benchmarks/mission_ab.py: another commit's package, exported and renamed, loads beside this one and
runs on its own modules; the same-mission check passes two runs of one seed and tells two seeds apart."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_exported_commit_runs_on_its_own_modules_seeds_told_apart(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import mission_ab

    mission_ab.export("HEAD", tmp_path)
    assert (tmp_path / "coopsim_ab" / "mission.py").exists() and not (tmp_path / "coopsim").exists()
    src = (tmp_path / "coopsim_ab" / "agents" / "base.py").read_text()
    assert "coopsim_ab.agents.topological" in src and "coopsim.agents" not in src
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        theirs = importlib.import_module("coopsim_ab.mission")
        assert Path(theirs.__file__).resolve().is_relative_to(tmp_path)
        from coopsim.mission import MissionOptions, run_mission

        assert theirs.MissionOptions is not MissionOptions

        def opts(mod, seed):
            return mod.MissionOptions(seed=seed, stop_when_reached=False, time_limit_s=3.0)

        # the exported package runs on its own modules (HEAD's; the working tree may differ from it)
        a = theirs.run_mission("earthquake", opts(theirs, 0))
        b = theirs.run_mission("earthquake", opts(theirs, 0))
        c = theirs.run_mission("earthquake", opts(theirs, 1))
        assert type(a).__module__ == "coopsim_ab.mission"
        assert Path(sys.modules["coopsim_ab.world.world"].__file__).resolve().is_relative_to(tmp_path)
        assert mission_ab.same_mission(a, b) == []
        diff = mission_ab.same_mission(a, c)
        assert any(d.startswith("trajectory") for d in diff), diff
        assert "coopsim.mission" in sys.modules and run_mission.__module__ == "coopsim.mission"
    finally:
        for name in [m for m in sys.modules if m == "coopsim_ab" or m.startswith("coopsim_ab.")]:
            del sys.modules[name]
