"""`coopsim serve` refuses bad start-up input: exit 2, a message naming what is wrong, no leftovers."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def _serve(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "coopsim", "serve", "--insecure", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_unbindable_address_exits_2_and_leaves_no_db(tmp_path: Path):
    db = tmp_path / "s.db"
    r = _serve("--listen", "tcp/192.0.2.1:7999", "--db", str(db), "--feature-names", "a,b")
    assert r.returncode == 2
    assert "tcp/192.0.2.1:7999" in r.stderr and "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir()), "a failed start must not leave a database behind"


def test_bad_config_flags_are_named_with_their_values(tmp_path: Path):
    r = _serve(
        "--listen", "tcp/127.0.0.1:17998", "--db", str(tmp_path / "s.db"), "--feature-names", "a,b",
        "--map-period", "-1", "--buffer", "0",
    )  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "map_period_s = -1.0" in r.stderr and "buffer_size = 0" in r.stderr
    assert "map_every" not in r.stderr  # only the fields that are wrong
