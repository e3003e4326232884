"""Builds into a shared folder are safe when several threads or processes make the same
artifact at once (two ``rcrid`` runs, or the test suite on several workers)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

RUNNER_SRC = "#include <stdio.h>\nint main(void) { puts(\"runner %d\"); return 0; }\n"


def test_concurrent_runner_compiles_into_one_folder_all_succeed(tmp_path):
    """Eight threads compile the same runner into one build folder: every one gets a
    working executable and the folder holds the source it was built from (was: one
    temporary name per process, so threads of one process overwrote and then missed
    each other's output)."""
    from rcrid.codegen.cosimrunner import compile_runner

    barrier = threading.Barrier(8)
    srcs = [RUNNER_SRC.replace("%d", "7")] * 8

    def build(src):
        barrier.wait()
        return compile_runner(src, tmp_path)

    with ThreadPoolExecutor(8) as pool:
        exes = list(pool.map(build, srcs))
    assert len(set(exes)) == 1
    out = subprocess.run([str(exes[0])], capture_output=True, text=True, check=True)
    assert out.stdout == "runner 7\n"
    assert (tmp_path / "cosim_runner.c").read_text() == srcs[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cosim_runner", "cosim_runner.c"]


def test_concurrent_processes_build_one_plant_fmu_once(tmp_path):
    """Two processes build the same plant FMU into one folder at once: the second waits
    for the first and reuses its FMU (the FMU's timestamp shows one build), and the
    folder holds nothing but the FMU."""
    script = textwrap.dedent(f"""
        import sys, zipfile
        from rcrid.commands.build_fmus import build_plant_file, plant_file
        p = build_plant_file(plant_file("three_mass"), {str(tmp_path)!r}, versions=(2,))[2]
        with zipfile.ZipFile(p) as z:
            md = z.read("modelDescription.xml").decode()
        print(md.split('generationDateAndTime="')[1].split('"')[0], p.stat().st_ino)
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    stamps = {o[0].strip() for o in outs}
    assert len(stamps) == 1, stamps  # the same file (inode), written once
    assert [p.name for p in Path(tmp_path).iterdir()] == ["three_mass_fmi2.fmu"]
