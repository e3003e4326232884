"""``rcrid hil`` end to end (short runs)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from hil.record import replay
from rcrid.cli import main


def test_cli_hil_lockstep_three_mass(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["--quiet", "hil", "three_mass_3p5hz", "--out", str(out), "--duration", "0.1",
               "--log-format", "asc", "--fault", "drop=0.03", "--fault-seed", "3",
               "--no-verify"])  # the injected drops are deadline misses beyond [verify]
    assert rc == 0
    text = capsys.readouterr().out
    assert "rcrid hil: three_mass_3p5hz" in text and "deadline misses" in text
    res = json.loads((out / "results.json").read_text())
    h = res["hil"]
    dropped = h["faults_injected"]["actuator"]["drop"]
    assert dropped > 10 and "faults injected (actuator)" in text
    assert h["ticks"] == 1000 and h["missed"] == dropped and h["final_state"] == "run"
    assert h["mode"] == "lockstep" and h["transport"] == "virtual"
    arts = res["artifacts"]
    for key in ("hil_dbc", "hil_traffic", "hil_npz", "hil_csv", "hil_summary"):
        assert (out / arts[key]).is_file()
    sig = np.load(out / arts["hil_npz"])
    rp = replay(out / arts["hil_traffic"], out / arts["hil_dbc"])
    np.testing.assert_array_equal(rp["v"], sig["v"])
    np.testing.assert_array_equal(rp["s"], sig["s"])
    # the move is on: the plant moved towards the reference
    assert sig["y"][-1, 0] > 0


def test_cli_hil_errors(tmp_path, capsys):
    if not os.path.exists("/sys/class/net/vcan0"):
        rc = main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "a"), "--transport",
                   "socketcan"])
        assert rc == 2 and "vcan" in capsys.readouterr().err
    rc = main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "b"), "--transport", "socket",
               "--controller", "python"])
    assert rc == 2 and "--controller c" in capsys.readouterr().err
    rc = main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "d"), "--fault", "drop=2"])
    assert rc == 2 and "[0, 1]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "c"), "--transport", "udp"])
