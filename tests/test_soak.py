"""The short version of benchmarks/soak_server.py (the full one: 4 robots x 30 simulated minutes):
4 robots x 1.5 simulated minutes against `coopsim serve --credentials`, one SIGKILL (seed 1: it falls
after the hostile window), 30 % loss, a hostile peer at >= 1000 msg/s. Every acked observation stored
exactly once, all stored in the end, integrity ok, bounded RSS; the latency ratio is reported, not
checked (one kill dominates it in so short a run)."""

import sys
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("cryptography")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


@pytest.mark.slow
def test_short_soak(tmp_path, capsys):
    import soak_server

    code = soak_server.main(
        [
            "--sim-minutes",
            "1.5",
            "--kills",
            "1",
            "--seed",
            "1",
            "--latency-limit",
            "0",
            "--dir",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    assert "acked-but-missing 0, duplicates 0, unacked at end 0" in out
    assert "PRAGMA integrity_check: ok" in out
