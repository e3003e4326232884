"""Packaging: the wheel carries every package and the data packages.

Builds a wheel of a copy of the source tree without build isolation (a few seconds, no
network) and checks its file list; then runs the CLI from the unpacked wheel in another
folder, so that the data packages are found through importlib.resources, not the source
tree.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
SKIP_DIRS = {"__pycache__", "build", ".hypothesis"}
DATA_PACKAGES = {"templates": "rcrid/templates", "fmus": "rcrid/fmus", "studies": "rcrid/studies"}
# top-level source folders installed inside rcrid, so that rcrid claims no generic global name
CODE_PACKAGES = {"codegen": "rcrid/codegen", "hil": "rcrid/hil"}


def _installed(rel: Path) -> str:
    """Where a source file lands in the wheel."""
    top = rel.parts[0]
    dst = CODE_PACKAGES.get(top) or DATA_PACKAGES.get(top) or top
    return Path(dst, *rel.parts[1:]).as_posix()


def _files(top: str) -> list[Path]:
    out = []
    for root, dirs, files in os.walk(REPO / top):
        dirs[:] = [d for d in dirs if d not in SKIP_DIRS]
        for f in files:
            if not f.endswith((".pyc", ".so", ".o")) and not f.startswith("."):
                out.append(Path(root, f).relative_to(REPO))
    return sorted(out)


def test_every_python_package_is_listed_in_pyproject():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    for top in ("rcrid", "codegen", "hil"):
        for init in (REPO / top).rglob("__init__.py"):
            if SKIP_DIRS & set(init.parts):
                continue
            pkg = _installed(init.parent.relative_to(REPO)).replace("/", ".")
            assert pkg in listed, f"package {pkg} is missing from [tool.setuptools] packages"
    assert not {"codegen", "hil"} & listed, "codegen/ and hil/ install as rcrid.codegen, rcrid.hil"
    for src, dst in {**DATA_PACKAGES, **CODE_PACKAGES}.items():
        assert dst.replace("/", ".") in listed
        assert PYPROJECT["tool"]["setuptools"]["package-dir"][dst.replace("/", ".")] == src


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for top in ("rcrid", "codegen", "hil", *DATA_PACKAGES):
        for rel in _files(top):
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    dist = tmp / "dist"
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
         "--no-index", "-q", "-w", str(dist), str(src)],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    wheels = list(dist.glob("rcrid-*.whl"))
    assert len(wheels) == 1
    return wheels[0]


def test_wheel_contains_packages_and_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for top in ("rcrid", "codegen", "hil"):
        for rel in _files(top):
            if rel.suffix == ".py":
                assert _installed(rel) in names, f"{rel} missing from the wheel"
    assert not any(n.startswith(("codegen/", "hil/")) for n in names)
    for src, dst in DATA_PACKAGES.items():
        files = _files(src)
        assert files, f"{src}/ is empty"
        for rel in files:
            inside = f"{dst}/{rel.relative_to(src).as_posix()}"
            assert inside in names, f"{rel} is not installed as {inside}"
    assert not any("fmus/build" in n or n.endswith(".fmu") for n in names)
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)
    entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "rcrid = rcrid.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_unpacked_wheel_runs_from_another_folder(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = (
        "import importlib.resources as r, rcrid, rcrid.study as s;"
        "import rcrid.hil.dbc, rcrid.codegen.fmu;"
        "print(rcrid.__file__);"
        "print(sorted(p.name for p in r.files('rcrid.templates').iterdir()));"
        "print(sorted(p.name for p in r.files('rcrid.fmus').iterdir()));"
        "print(sorted(s.shipped_studies()))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith(str(site))  # the wheel's copy, not the source tree
    assert "__init__.py" in lines[1]
    assert "three_mass_3p5hz" in lines[3]
    out = subprocess.run([sys.executable, "-m", "rcrid", "study", "three_mass_3p5hz"],
                         cwd=elsewhere, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert str(site) in out.stdout  # the study came from the installed data package
