"""A wheel built by `python -m build` installs outside the repository and runs its CLI."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The package's wheel, built from a copy of the tracked sources (the repository's own
    folder gets no build/ or egg-info), with the build tools already installed here (offline)."""
    src = tmp_path_factory.mktemp("src")
    tracked = subprocess.run(
        ["git", "ls-files", "pyproject.toml", "README.md", "paper_repro"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for name in tracked:
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist)],
        cwd=src,
        capture_output=True,
        text=True,
        check=True,
    )
    (whl,) = dist.glob("*.whl")
    return whl


def test_wheel_holds_the_package_and_its_entry_point(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "paper_repro/cli.py" in names and "paper_repro/theory/zhang.py" in names
    assert not [n for n in names if n.startswith(("tests/", "notebooks/", "results/"))]
    (entry,) = [n for n in names if n.endswith("entry_points.txt")]
    assert "paper-repro = paper_repro.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_wheel_installs_in_a_clean_venv_and_runs_help(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    # The dependencies come from this environment's site-packages, added as a plain path: its
    # .pth files (the editable install of the repository among them) are not run, so the
    # package can only come from the wheel.
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheel)],
        check=True,
        capture_output=True,
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run(
        [str(py), "-c", "import paper_repro; print(paper_repro.__file__)"],
        cwd=work,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(site), where
    out = subprocess.run(
        [str(venv / "bin" / "paper-repro"), "--help"],
        cwd=work,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    for command in ("train", "evaluate", "sweep", "figures", "play"):
        assert command in out
