import subprocess
import sys

import rcrid


def test_version_cli():
    out = subprocess.run(
        [sys.executable, "-m", "rcrid.cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert rcrid.__version__ in out.stdout
