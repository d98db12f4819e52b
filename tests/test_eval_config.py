"""Evaluation configs: seeds, variants → mission options, and bad configs refused naming file and field."""

import re
from pathlib import Path

import pytest

from coopsim import cli
from coopsim.eval.config import (
    ConfigError,
    load_config,
    parse_seeds,
    parse_variant,
    variants_from_args,
)
from coopsim.eval.runner import EvalError

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "eval"


def _write(tmp_path: Path, text: str, name: str = "cfg.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """
title = "t"
scenarios = ["earthquake"]
seeds = "0-2"
time_limit_s = 30
[variants.team]
policy = "topological"
[variants.ground]
policy = "random_walk"
team = ["ground"]
comms_loss = 0.3
features = ["laser", "cam"]
overrides = { "robots[0].sensors.laser.beams" = 361 }
"""


def test_seed_ranges():
    assert parse_seeds("0-19") == tuple(range(20))
    assert parse_seeds("0,3,5-7") == (0, 3, 5, 6, 7)
    assert parse_seeds(3) == (0, 1, 2)
    assert parse_seeds([4, 2]) == (4, 2)
    for bad in ("5-2", "a", "1,1", "", "-3", 0, True, [1, "x"]):
        with pytest.raises(ValueError):
            parse_seeds(bad)


def test_good_config_expands_to_mission_options(tmp_path):
    batch = load_config(_write(tmp_path, GOOD))
    specs = batch.specs()
    assert len(specs) == 2 * 3
    ground = [s for s in specs if s.variant == "ground"][0]
    assert ground.overrides == {
        "policy": "random_walk",
        "team": ["ground"],
        "time_limit_s": 30.0,
        "overrides": {
            "comms.loss": 0.3,
            "mission.features": ["laser", "cam"],
            "robots[0].sensors.laser.beams": 361,
        },
    }
    assert [s.seed for s in specs if s.variant == "team"] == [0, 1, 2]
    assert batch.out_dir() == Path("eval_out") / "cfg"


@pytest.mark.parametrize(
    "text, where",
    [
        ('scenarios = ["earthquake"]\n[variants.a]\npolicy = "nope"\n', "variants.a.policy"),
        ('scenarios = ["earthquake"]\n[variants.a]\npolcy = "oracle"\n', "variants.a.polcy: unknown key"),
        ('scenarios = ["earthquake"]\nseeds = "3-1"\n[variants.a]\n', "seeds"),
        ('scenarios = ["earthquake"]\n', "variants: missing required field"),
        ("scenarios = []\n[variants.a]\n", "scenarios"),
        ('scenarios = ["no_such_scenario"]\n[variants.a]\n', "scenarios[0]"),
        ('scenarios = ["earthquake"]\n[variants.a]\nteam = ["ghost"]\n', "variants.a.team"),
        ('scenarios = ["earthquake"]\n[variants.a]\ncomms_loss = 1.5\n', "variants.a.comms_loss"),
        (
            'scenarios = ["earthquake"]\n[variants.a]\noverrides = { "mission.time_limit_s" = -1 }\n',
            "variants.a.overrides: earthquake: mission.time_limit_s",
        ),
        (
            'scenarios = ["earthquake"]\n[variants.a]\noverrides = { "robots[7].start.x" = 1 }\n',
            "robots[7]",
        ),
        (
            'scenarios = ["earthquake"]\n[variants.a]\ncomms_loss = 0.1\n'
            'overrides = { "comms.loss" = 0.2 }\n',
            "set both",
        ),
        ('scenarios = ["earthquake"]\nmetrics = ["victims_fund"]\n[variants.a]\n', "metrics"),
        ('scenarios = ["earthquake"]\n[variants."a|b"]\n', "variants.a|b"),
        ('scenarios = ["earthquake"]\nworkers = 0\n[variants.a]\n', "workers"),
        ("scenarios = [", "not valid TOML"),
    ],
)
def test_bad_configs_name_file_and_field(tmp_path, text, where):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert str(path) in msg and where in msg, msg


def test_missing_config_file(tmp_path, capsys):
    assert cli.main(["eval", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert "none.toml" in err and "Traceback" not in err


def test_bad_config_exits_2_via_cli(tmp_path, capsys):
    path = _write(tmp_path, 'scenarios = ["earthquake"]\n[variants.a]\npolicy = "nope"\n')
    assert cli.main(["eval", str(path)]) == 2
    err = capsys.readouterr().err
    assert "variants.a.policy" in err and "Traceback" not in err


def test_variant_flags():
    assert parse_variant("team") == ("team", {})
    name, table = parse_variant('policy=random_walk,team=["ground", "air"],mission.features=["imu"]')
    assert table == {
        "policy": "random_walk",
        "team": ["ground", "air"],
        "overrides": {"mission.features": ["imu"]},
    }
    assert name == "policy-random_walk_team-groundair"
    assert parse_variant("name=lossy,comms_loss=0.3") == ("lossy", {"comms_loss": 0.3})
    chosen = variants_from_args(["b", "name=c,policy=oracle"], {"a": {}, "b": {"policy": "random_walk"}})
    assert chosen == {"b": {"policy": "random_walk"}, "c": {"policy": "oracle"}}
    with pytest.raises(EvalError, match="no such variant"):
        variants_from_args(["zz"], {"a": {}})
    with pytest.raises(EvalError, match="key=value"):
        parse_variant("policy=oracle,junk")


def test_shipped_example_configs_are_valid():
    files = sorted(CONFIGS.glob("*.toml"))
    assert {f.stem for f in files} >= {"team_comparison", "feature_sets"}
    for f in files:
        batch = load_config(f)
        assert len(batch.specs()) >= 2


def test_options_checked_against_mission_options(tmp_path):
    base = 'scenarios = ["earthquake"]\n[variants.a]\n'
    assert (
        load_config(_write(tmp_path, base + "options = { radio = false }\n")).specs()[0].overrides["radio"]
        is False
    )
    for bad in (
        "options = { seed = 3 }\n",
        "options = { nonsense = 1 }\n",
        'options = { policy = "oracle" }\n',
    ):
        with pytest.raises(ConfigError, match="variants.a"):
            load_config(_write(tmp_path, base + bad))


def test_server_config_options_are_checked_at_load_time(tmp_path):
    """``options.server_config`` is a table of ServerConfig changes, refused at load time when a field
    is unknown, of the wrong type, out of range or not finite (the mission would fail much later)."""
    base = 'scenarios = ["earthquake"]\n[variants.a]\n'
    ok = load_config(_write(tmp_path, base + "options = { server_config = { coobs_dt_s = 0.3 } }\n"))
    assert ok.specs()[0].overrides["server_config"] == {"coobs_dt_s": 0.3}
    off = load_config(_write(tmp_path, base + "options = { server_config = { em_missing_aware = false } }\n"))
    assert off.specs()[0].overrides["server_config"] == {"em_missing_aware": False}
    for bad, word in (
        ("{ nope = 1 }", "unknown fields"),
        ("{ coobs_dt_s = -1.0 }", "coobs_dt_s"),
        ("{ coobs_dt_s = inf }", "finite"),
        ("{ coobs_dt_s = [1] }", "coobs_dt_s"),
        ('{ em_missing_aware = "no" }', "em_missing_aware"),
        ("{ em_missing_aware = 0 }", "em_missing_aware"),
        ('{ em_view_search = "yes" }', "em_view_search"),
        ("{ em_view_weights = 1 }", "em_view_weights"),
        ("{ em_per_view = 1 }", "em_per_view"),
        ("{ em_per_view = true, em_view_search = true }", "not with em_view_search"),
        ("{ em_per_view_members = 0 }", "em_per_view_members"),
        ("{ em_per_view_members = 2.5 }", "em_per_view_members"),
        ("3", "table"),
    ):
        with pytest.raises(ConfigError, match=word):
            load_config(_write(tmp_path, base + f"options = {{ server_config = {bad} }}\n"))


def test_horizon_variants_configure_the_topological_policy(tmp_path, monkeypatch):
    import coopsim.mission
    from coopsim.eval import runs
    from coopsim.eval.runner import RunSpec

    text = (
        'scenarios = ["earthquake"]\n[variants.fixed]\nhorizon = 4\n[variants.variable]\nhorizon_max = 12\n'
        '[variants.slow_oracle]\npolicy = "oracle"\npolicy_config = { arrive_m = 3.5, dwell_s = 1 }\n'
    )
    opts = {s.variant: s.overrides for s in load_config(_write(tmp_path, text)).specs()}
    assert opts["fixed"]["policy_config"] == {"navigator.Delta": 4, "navigator.L": None}
    assert opts["variable"]["policy_config"] == {"navigator.L": 12}
    # the worker hands the built config to the policy factories
    seen = {}

    def fake_run(scenario, options):
        seen["options"] = options
        return coopsim.mission.MissionResult(metrics={"victims_found": 2})

    monkeypatch.setattr(coopsim.mission, "run_mission", fake_run)
    row = runs.run_spec(RunSpec("earthquake", 3, "slow_oracle", opts["slow_oracle"]))
    o = seen["options"]
    assert row["victims_found"] == 2 and o.seed == 3 and o.policy == "oracle"
    assert (o.policy_kwargs["config"].arrive_m, o.policy_kwargs["config"].dwell_s) == (3.5, 1)
    runs.run_spec(RunSpec("earthquake", 0, "fixed", opts["fixed"]))
    nav = seen["options"].policy_kwargs["config"].navigator
    assert (nav.Delta, nav.L) == (4, None)


@pytest.mark.parametrize(
    "body, where",
    [
        ("horizon = 4\nhorizon_max = 8\n", "exclude each other"),
        ('policy = "oracle"\nhorizon = 4\n', "topological policy only"),
        ('policy_config = { "navigator.Dlta" = 4 }\n', "navigator.Dlta: no field 'Dlta'"),
        ('policy_config = { "navigator.Delta" = 0 }\n', "navigator.Delta"),
        ("horizon = 0\n", "variants.a.horizon"),
    ],
)
def test_bad_policy_config(tmp_path, body, where):
    with pytest.raises(ConfigError, match=re.escape(where)):
        load_config(_write(tmp_path, 'scenarios = ["earthquake"]\n[variants.a]\n' + body))


def test_ground_policy_variants_fly_the_same_blimp(tmp_path, monkeypatch):
    """ground_policy (and its config) reach MissionOptions; the navigation config's four variants all fly
    the topological blimp."""
    import coopsim.mission
    from coopsim.eval import runs

    text = (
        'scenarios = ["earthquake"]\n[variants.o]\npolicy = "topological"\nground_policy = "oracle"\n'
        "ground_policy_config = { arrive_m = 2.0 }\npolicy_config = { learn_s = 20.0 }\n"
    )
    spec = load_config(_write(tmp_path, text)).specs()[0]
    assert spec.overrides["ground_policy"] == "oracle"
    assert spec.overrides["ground_policy_config"] == {"arrive_m": 2.0}
    seen = {}

    def fake_run(scenario, options):
        seen["options"] = options
        return coopsim.mission.MissionResult(metrics={})

    monkeypatch.setattr(coopsim.mission, "run_mission", fake_run)
    runs.run_spec(spec)
    o = seen["options"]
    assert o.policy == "topological" and o.policy_kwargs["config"].learn_s == 20.0
    name, kw = o.policy_for("atrv_jr")
    assert name == "oracle" and kw["config"].arrive_m == 2.0
    assert o.policy_for("blimp")[1]["config"].learn_s == 20.0
    nav = load_config(CONFIGS / "navigation.toml")
    assert set(nav.config.variants) == {"topological", "bearing", "random_walk", "oracle"}
    for v in nav.config.variants.values():
        assert v.policy == "topological" and v.ground_policy is not None
    assert len(nav.config.seeds) == 16
    for body, where in (
        ("ground_policy_config = { arrive_m = 2.0 }\n", "needs ground_policy"),
        ('ground_policy = "nosuch"\n', "variants.a.ground_policy"),
        ('ground_policy = "oracle"\nground_policy_config = { nope = 1 }\n', "no field 'nope'"),
    ):
        with pytest.raises(ConfigError, match=re.escape(where)):
            load_config(_write(tmp_path, 'scenarios = ["earthquake"]\n[variants.a]\n' + body))


def test_a_ground_policy_path_that_would_do_nothing_is_refused():
    """``TopologicalConfig.ground.navigator`` is replaced by the top-level ``navigator`` (the ground
    role's planner): a variant setting ``ground.navigator.*`` would run the default silently, so it is
    refused with the path to use."""
    from coopsim.eval.runs import policy_config

    with pytest.raises(ValueError, match="ground.navigator: set navigator instead"):
        policy_config("topological", {"ground.navigator.aerial_links": True})
    with pytest.raises(ValueError, match="ground.behavior: set behavior instead"):
        policy_config("topological", {"ground.behavior.V": 0.5})
    cfg = policy_config("topological", {"navigator.aerial_links": True})
    assert cfg.ground_config().navigator.aerial_links
