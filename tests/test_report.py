"""The HTML report: self-contained, every figure embedded and rendered by a real browser."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess

import numpy as np
import pytest

from rcrid import plots
from rcrid.errors import InputError
from rcrid.report import Figure_, Section, Table, fmt, render_report


def _figures(tmp_path):
    f = np.logspace(-1, 2, 200)
    s = 2j * np.pi * f
    P = 1 / (s**2 + 0.5 * s + 100)
    C = 50 * (s + 3) / s
    return [
        Figure_(plots.bode_magnitudes(f, {"P": P, "C": C}, tmp_path / "bode.png"), "Bode"),
        Figure_(plots.nyquist({"PC": P * C}, tmp_path / "nyq.png"), "Nyquist"),
        Figure_(plots.model_set_bode(f, P, P * 1.01, np.abs(P) * 0.9, np.abs(P) * 1.1,
                                     tmp_path / "set.png"), "model set"),
        Figure_(plots.order_cost([2, 4, 6], [1.0, 0.3, 0.29], [1.1, 0.5, 0.6], 4,
                                 tmp_path / "cost.png"), "W(nx)"),
        Figure_(plots.time_series(np.arange(10) * 0.1, [("e [m]", {"e": np.ones(10)}),
                                                          ("u [V]", {"u": np.zeros(10)})],
                                  tmp_path / "ts.png", limits={1: (-10, 10)}), "time"),
    ]


def test_report_is_self_contained(tmp_path):
    figs = _figures(tmp_path)
    out = render_report(tmp_path / "r.html", "Study <x>", [
        Section("Figures", paragraphs=["a < b"], figures=figs),
        Section("Tables", tables=[Table("T", ["nx", "γ"], [[2, 0.5], [4, None]])]),
    ])
    html = out.read_text()
    # no network references at all
    assert not re.search(r"(src|href)=\"(https?:)?//", html)
    # every figure is embedded byte for byte
    blobs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(blobs) == len(figs)
    for blob, fig in zip(blobs, figs, strict=True):
        assert base64.b64decode(blob) == fig.path.read_bytes()
    # user text is escaped
    assert "Study &lt;x&gt;" in html and "a &lt; b" in html
    assert "<td class=\"\">–</td>" in html  # None shown as a dash


def test_missing_or_unsupported_figure_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        render_report(tmp_path / "r.html", "t", [Section("s", figures=[
            Figure_(tmp_path / "nope.png", "x")])])
    bad = tmp_path / "f.gif"
    bad.write_bytes(b"GIF89a")
    with pytest.raises(InputError, match="unsupported type"):
        render_report(tmp_path / "r.html", "t", [Section("s", figures=[Figure_(bad, "x")])])


def test_fmt():
    assert fmt(None) == "–"
    assert fmt(0.123456789) == "0.1235"
    assert fmt(3) == "3"
    assert fmt(float("inf")) == "∞"
    assert fmt(True) == "yes"


def _browser():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def render_check(html_path, browser) -> tuple[int, int]:
    """Load the page in headless Chromium and return (figures decoded, figures total)."""
    out = subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", f"--user-data-dir={html_path.parent / 'chromium-profile'}",
         "--virtual-time-budget=5000", "--dump-dom", html_path.as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    m = re.search(r'id="render-check" data-ok="(\d+)" data-total="(\d+)"', out.stdout)
    assert m, f"render check marker missing; chromium said: {out.stderr[-2000:]}"
    return int(m.group(1)), int(m.group(2))


def test_report_renders_in_headless_browser(tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium to run this check)")
    figs = _figures(tmp_path)
    out = render_report(tmp_path / "r.html", "render", [Section("Figures", figures=figs)])
    ok, total = render_check(out, browser)
    assert total == len(figs)
    assert ok == total


def test_report_rows_of_the_saturation_section():
    from rcrid.report import saturation_rows

    assert saturation_rows(None) == []
    sat = {"count": {"u1": 86, "u2": 0}, "total": 86, "first_s": 2.5283, "last_s": 2.5368,
           "band_m": 1e-6, "recovery_time_s": 3.5779, "recovered": True}
    rows = dict((k, v) for k, v in saturation_rows(sat))
    assert rows["samples at the actuator limit: u1"] == 86
    assert rows["samples at the actuator limit: u2"] == 0
    assert rows["saturated from [s] .. to [s]"] == "2.5283 .. 2.5368"
    assert rows["recovery after the last saturated sample [s]"] == "3.578 (to +-1e-06 m)"
    # not recovered (results.json writes the infinite time as null)
    rows = dict(saturation_rows({**sat, "recovery_time_s": None, "recovered": False}))
    assert "not recovered" in rows["recovery after the last saturated sample [s]"]
    rows = dict(saturation_rows({**sat, "band_m": None, "recovery_time_s": None,
                                 "recovered": None}))
    assert "settle_band_m" in rows["recovery after the last saturated sample [s]"]
    # nothing saturated: the count only
    rows = saturation_rows({"count": {"u1": 0}, "total": 0, "first_s": None, "last_s": None,
                            "band_m": 1e-6, "recovery_time_s": None, "recovered": None})
    assert [r[0] for r in rows] == ["samples at the actuator limit: u1",
                                    "samples with any actuator at its limit"]
