"""A wheel built from the working tree installs in a fresh venv and `coopsim scenario check` works there,
from a directory outside the checkout.

To stay fast and offline-friendly for the dependencies, the fresh venv gets the wheel with --no-deps
and sees the project venv's already-installed dependencies through a path entry (a ``.pth`` line, so
that venv's own .pth files — including coopsim's editable-install hook — are not processed). The build
itself runs pip's isolated build (it fetches setuptools/wheel, from the local cache when possible).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _copy_source(dst: Path) -> None:
    """Copy what a wheel build needs (working-tree state) so the build never writes into the checkout."""
    dst.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, dst / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "dist")
    for name in ("coopsim", "robots", "scenarios"):
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, dst / name, ignore=ignore)


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 180):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    _copy_source(src)
    dist = tmp / "dist"
    proc = _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)], tmp)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (wheel,) = dist.glob("coopsim-*.whl")

    venv = tmp / "venv"
    proc = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp)
    assert proc.returncode == 0, proc.stderr
    py = venv / "bin" / "python"
    proc = _run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", str(wheel)], tmp
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    site = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp)
    purelib = Path(site.stdout.strip())
    (purelib / "_coopsim_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    outside = tmp / "elsewhere"
    outside.mkdir()
    return {"wheel": wheel, "venv": venv, "py": py, "cwd": outside}


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    return env


def test_wheel_contains_data_files(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for folder in ("scenarios", "robots"):
        files = sorted(p for p in (ROOT / folder).rglob("*") if p.is_file() and "__pycache__" not in p.parts)
        assert files, f"{folder}/ is empty in the checkout"
        for p in files:
            assert f"coopsim/data/{folder}/{p.relative_to(ROOT / folder).as_posix()}" in names
    assert "coopsim/scenario/model.py" in names


def test_installed_coopsim_runs_outside_the_checkout(installed):
    venv, cwd = installed["venv"], installed["cwd"]
    exe = str(venv / "bin" / "coopsim")
    proc = _run([exe, "scenario", "check", "earthquake", "indoor_lab"], cwd, _env())
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith("earthquake: ok, earthquake, 2 robots"), proc.stdout
    assert lines[1].startswith("indoor_lab: ok"), proc.stdout

    # the package and its data come from the fresh venv, not from the checkout
    probe = (
        "import coopsim, coopsim.resources as r; "
        "print(coopsim.__file__); print(r.data_dir('scenarios')); print(r.robot_urdf('atrv_jr'))"
    )
    proc = _run([str(installed["py"]), "-c", probe], cwd, _env())
    assert proc.returncode == 0, proc.stderr
    for line in proc.stdout.strip().splitlines():
        assert Path(line).resolve().is_relative_to(venv.resolve()), line

    proc = _run([exe, "--help"], cwd, _env())
    assert proc.returncode == 0 and "scenario" in proc.stdout

    bad = cwd / "bad.toml"
    bad.write_text('name = "x"\n[site]\nsize = [10, 10]\n')
    proc = _run([exe, "scenario", "check", str(bad)], cwd, _env())
    assert proc.returncode == 2
    assert "bad.toml" in proc.stderr and "robots: missing required field" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_installed_coopsim_runs_a_mission_outside_the_checkout(installed):
    """`coopsim run` from the wheel finds the shipped scenario and the robots' URDFs in the venv and
    writes its report and recording (5 s of the earthquake mission)."""
    venv, cwd = installed["venv"], installed["cwd"]
    exe = str(venv / "bin" / "coopsim")
    cmd = [exe, "-q", "run", "earthquake", "--time-limit", "5", "--no-progress", "--record", "r.rrd"]
    proc = _run([*cmd, "--out", "report"], cwd, _env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("earthquake seed 0: "), proc.stdout
    report = (cwd / "report" / "report.json").read_text()
    assert '"scenario": "earthquake"' in report
    assert (cwd / "r.rrd").stat().st_size > 10_000
    assert "Traceback" not in proc.stderr
