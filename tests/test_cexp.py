"""Regression of the issue-3 acceptance numbers: C_exp bandwidth and J(Po, C_exp).

The reference values were produced by this code (rcrid cexp) and are checked to 1e-6
relative; the bandwidth must also equal 0.85 fBW (C_exp is tuned to cross there), and the
exact J must not be below the grid value.
"""

import pytest

from rcrid.cexp import cexp_case
from rcrid.cli import main

REFERENCE = {
    # fBW: (bandwidth Hz, J on the benchmark grid, exact J, exact peak frequency Hz)
    0.45: (0.3825, 6.481101155045786, 6.661546729177876, 0.0),
    3.5: (2.975, 8.397203492645007, 8.510212924988473, 12.712572816899256),
    345.0: (293.25, 6.663210128708326, 6.663210453330946, 0.0),
}


@pytest.mark.parametrize("fbw", sorted(REFERENCE))
def test_cexp_regression(fbw):
    bw, jg, je, fpk = REFERENCE[fbw]
    r = cexp_case(fbw)
    assert r["bandwidth_hz"][0] == pytest.approx(bw, rel=1e-9)
    assert r["bandwidth_hz"][0] == pytest.approx(0.85 * fbw, rel=1e-9)
    assert r["J_grid"] == pytest.approx(jg, rel=1e-6)
    assert r["J_exact"] == pytest.approx(je, rel=1e-6)
    assert r["J_exact"] >= r["J_grid"] * (1 - 1e-12)
    assert r["f_peak_hz"] == pytest.approx(fpk, rel=1e-3, abs=1e-6)
    assert r["closed_loop_poles_max_real"] < 0


def test_cexp_cli_prints_the_three_cases(capsys):
    assert main(["cexp"]) == 0
    out = capsys.readouterr().out
    for txt in ("0.3825", "2.975", "293.25", "6.481101", "8.397203", "6.663210", "8.510213"):
        assert txt in out


def test_cexp_cli_rejects_destabilizing_case(capsys):
    # C_exp (built for double-integrator-like plants) does not stabilize the two-mass
    # suspension at 1 Hz: a clear one-line error and a non-zero exit status
    assert main(["cexp", "1", "--plant", "two_mass"]) != 0
    assert "does not stabilize" in capsys.readouterr().err


def test_cexp_of_a_study_uses_its_controller(tmp_path, capsys):
    """A study with a [controller] PID: rcrid cexp reports that PID's loop, not Table 7.1's."""
    import json

    from rcrid.cli import main

    p = tmp_path / "pid.toml"
    p.write_text('[plant]\nkind = "three_mass"\n[design]\nfbw_hz = 3.5\n[controller]\n'
                 'kind = "pid"\nkp = 840.0\nki = 1590.0\nkd = 135.0\ntau = 0.005\n')
    assert main(["cexp", str(p), "three_mass_3p5hz", "--json", str(tmp_path / "c.json")]) == 0
    pid, table = json.loads((tmp_path / "c.json").read_text())
    assert "PID" in pid["controller"] and table["controller"].startswith("C_exp")
    assert pid["k_c"] is None and table["k_c"]
    assert abs(pid["bandwidth_hz"][0] - table["bandwidth_hz"][0]) > 0.5
    assert abs(pid["J_exact"] - table["J_exact"]) > 1.0
    assert "PID" in capsys.readouterr().out
