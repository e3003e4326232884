"""The self-contained HTML report of a run.

:func:`render_report` assembles sections of paragraphs, tables and figures into one HTML file
(template ``templates/report/report.html.j2``). Figures are embedded as base64 data URIs and
the page loads nothing from a network, so it can be mailed or opened offline.
"""

from __future__ import annotations

import base64
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2

from rcrid.errors import InputError

__all__ = ["Table", "Figure_", "Section", "render_report", "fmt", "verification_section"]

_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


def fmt(value: Any, digits: int = 4) -> str:
    """Format a table cell: numbers with ``digits`` significant digits, None as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "∞" if value > 0 else "-∞"
        return f"{value:.{digits}g}"
    return str(value)


@dataclass
class Table:
    """A table: caption, header row and body rows (cells are formatted with :func:`fmt`)."""

    caption: str
    header: Sequence[str]
    rows: Sequence[Sequence[Any]]
    #: optional CSS class per body row ("fail" marks a failed check)
    row_classes: Sequence[str] = ()


@dataclass
class Figure_:
    """A figure file (PNG, SVG or JPEG) with its caption."""

    path: str | Path
    caption: str


@dataclass
class Section:
    """A report section."""

    title: str
    paragraphs: Sequence[str] = field(default_factory=list)
    tables: Sequence[Table] = field(default_factory=list)
    figures: Sequence[Figure_] = field(default_factory=list)


def _embed(fig: Figure_) -> dict[str, str]:
    p = Path(fig.path)
    mime = _MIME.get(p.suffix.lower())
    if mime is None:
        raise InputError(f"report figure {str(p)!r}: unsupported type {p.suffix!r}; "
                         f"use one of {', '.join(sorted(_MIME))}")
    if not p.is_file():
        raise InputError(f"report figure {str(p)!r} does not exist")
    return {"mime": mime, "data": base64.b64encode(p.read_bytes()).decode("ascii"),
            "caption": fig.caption}


def _anchor(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-") or "section"


def render_report(
    path: str | Path,
    title: str,
    sections: Sequence[Section],
    subtitle: str = "",
) -> Path:
    """Write a self-contained HTML report.

    Parameters
    ----------
    path : str or Path
        HTML file to write.
    title, subtitle : str
        Page heading and the line under it.
    sections : sequence of Section
        In page order. Every figure file must exist; it is embedded.

    Returns
    -------
    Path
        The written file.

    Examples
    --------
    >>> fig = Figure_("figures/cost.png", "W(nx)")
    >>> sec = Section("Order selection", figures=[fig])
    >>> render_report("runs/x/report.html", "three_mass_3p5hz", [sec])  # doctest: +SKIP
    """
    env = jinja2.Environment(
        loader=jinja2.FunctionLoader(
            lambda name: resources.files("rcrid.templates").joinpath(name).read_text("utf-8")),
        autoescape=True, undefined=jinja2.StrictUndefined,
    )
    tpl = env.get_template("report/report.html.j2")
    secs = [{
        "title": s.title,
        "anchor": _anchor(s.title),
        "paragraphs": list(s.paragraphs),
        "tables": [{"caption": t.caption, "header": list(t.header),
                    "rows": [[fmt(c) for c in r] for r in t.rows],
                    "row_classes": [str(c) for c in t.row_classes]
                    + [""] * (len(t.rows) - len(t.row_classes))} for t in s.tables],
        "figures": [_embed(f) for f in s.figures],
    } for s in sections]
    html = tpl.render(title=title, subtitle=subtitle, sections=secs)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# the run report: figures and tables from the pipeline's stage results
# --------------------------------------------------------------------------------------------
def _freq(sys, f):
    from rcrid.frf import FRF, freqresp

    if isinstance(sys, FRF):  # measured data (a plant without a model): its own grid
        return sys.H
    return freqresp(sys, f)


def _loops(Po, C, f):
    """Open loop L = Po C, sensitivity S = (I + L)^-1 and T = L S on the grid."""
    import numpy as np

    L = _freq(Po, f) @ _freq(C, f)
    eye = np.eye(L.shape[1])[None]
    S = np.linalg.inv(eye + L)
    return L, S, L @ S


def _nyquist_curve(L):
    """SISO: L itself; MIMO: det(I + L) - 1 (its encirclements of -1 count as for SISO)."""
    import numpy as np

    if L.shape[1] == 1:
        return L[:, 0, 0]
    return np.linalg.det(np.eye(L.shape[1])[None] + L) - 1.0


def _diag(H):
    import numpy as np

    return np.stack([H[:, i, i] for i in range(H.shape[1])], axis=1)[:, :, None] \
        if H.shape[1] > 1 else H


def verification_section(ver: dict) -> Section:
    """The ``[verify]`` checks as a table, failures first (as results.json lists them)."""
    rows, classes = [], []
    for c in ver.get("criteria", []):
        unit = "" if c["unit"] == "1" else c["unit"]
        rows.append([c["status"].upper(), c["stage"], c["criterion"], c["measured"],
                     f"{c['relation']} {fmt(c['limit'])}", c["margin"], unit, c["detail"]])
        classes.append("fail" if c["status"] == "fail" else c["status"])
    n = f"{ver.get('failed', 0)} failed, {ver.get('passed', 0)} passed, " \
        f"{ver.get('skipped', 0)} skipped"
    verdict = ("Verification FAILED: " if ver.get("failed") else "Verification passed: ") + n \
        + ". Margins are in the criterion's unit, positive when the check passes."
    return Section("Verification", paragraphs=[verdict], tables=[Table(
        "[verify] criteria (failures first)",
        ["status", "stage", "criterion", "measured", "limit", "margin", "unit", "detail"],
        rows, row_classes=classes)])


def _guarantees_section(r: dict) -> Section | None:
    """Each guarantee with the frequency set it holds on, the band, and the model set's
    behaviour outside it (from results.json's ``frequency_sets``, controllers, checks)."""
    fs = r.get("frequency_sets")
    if not fs:
        return None
    paras = [f"Measured band: {fmt(fs['f_min_hz'])}-{fmt(fs['f_max_hz'])} Hz, "
             f"{fs['n_lines']} lines. Below the band the model set is {fs['below_band']}; "
             f"above it, {fs['above_band']}. The band is widened with frf.f_min_hz / "
             "frf.f_max_hz (a lower f_min_hz lengthens each multisine period of the "
             "experiment, period_s = 1/f_min_hz by default)."]
    rows = [["γ (model set size)", fs["gamma"]],
            ["(3.21) J_WC ≤ J(P̂, C_exp) + γ", fs["theorem_321"]],
            ["(3.23) J_WC ≤ J(Po, C_exp) + 2γ", fs["theorem_323"]],
            ["J(Po, C) = J_true", fs["J_true"]], ["J(P̂, C) = J_nominal", fs["J_nominal"]],
            ["J_WC(P_RCR, C)", fs["J_worst_case"]],
            ["J_WC over the band", fs["J_worst_case_band"]],
            ["order selection", fs["order_selection"]], ["synthesis", fs["synthesis"]]]
    for who, label in (("experimental", "C_exp"), ("robust", "C_RP")):
        c = r.get(who) or {}
        cert = c.get("certificate")
        if not cert:
            continue
        paras.append(
            f"{label}: J_WC ≤ {fmt(c.get('J_worst_case'), 7)} at every frequency "
            f"(certified: {cert['n_scales']} fixed D-scale interval(s), "
            f"{cert['n_hamiltonian']} Hamiltonian test(s); refined peak "
            f"{fmt(cert['peak'], 7)} at {fmt(cert['f_peak_hz'])} Hz, lower bound "
            f"{fmt(cert['lower'], 7)}, gap {fmt(cert['gap'], 2)}).")
        ex = c.get("off_band_excess")
        band = c.get("J_worst_case_band")
        if ex is not None and band is not None and ex > 1e-6 * abs(band):
            paras.append(
                f"{label}: the worst case over all frequencies exceeds the one over the band "
                f"({fmt(band, 7)}) by {fmt(ex, 3)}, at {fmt(c.get('f_peak_hz'))} Hz, outside "
                "the measured band: there the set is constrained only by its structure.")
    th = r.get("theorem_checks") or {}
    if th:
        paras.append(f"Theorem checks use consistent sets: (3.21) on {th.get('set_321')}, "
                     f"(3.23) on {th.get('set_323')}; a failure is reported as an error.")
    return Section("Guarantees and their frequency sets", paragraphs=paras,
                   tables=[Table("Frequency set of each figure", ["figure", "holds on"], rows)])


def saturation_rows(sat: dict | None) -> list[list]:
    """Report rows of results.json ``cosim.saturation`` (:func:`rcrid.verify.saturation_recovery`):
    samples at the limit per actuator and the recovery time after the last of them."""
    if not sat:
        return []
    rows: list[list] = [[f"samples at the actuator limit: {n}", c]
                        for n, c in sat.get("count", {}).items()]
    rows.append(["samples with any actuator at its limit", sat.get("total")])
    if sat.get("total"):
        rows.append(["saturated from [s] .. to [s]", f"{sat['first_s']:.4f} .. "
                     f"{sat['last_s']:.4f}"])
        rec = sat.get("recovery_time_s")
        band = sat.get("band_m")
        if band is None:
            text = "not computed (no verify.settle_band_m)"
        elif sat.get("recovered") is False or rec is None or math.isinf(rec):
            text = f"not recovered to +-{band:g} m by the end of the scenario"
        else:
            text = f"{rec:.4g} (to +-{band:g} m)"
        rows.append(["recovery after the last saturated sample [s]", text])
    return rows


def build_report(study, run, stages) -> Path:
    """Write ``run.path / "report.html"`` from the stage results that exist
    (``stages``: :class:`rcrid.stages.StageResults`).

    Sections follow the thesis' Chapter 7: coprime-factor fit (Fig. 7.4), model set
    (Fig. 7.5), order selection (Fig. 7.6, Table 7.2), controllers (Fig. 7.11), open loop
    against the shaped plant (Fig. 7.12), Nyquist (Fig. 7.13), sensitivities (Fig. 7.14),
    performance tables (Tables 7.3 to 7.5), discretization, co-simulation and HIL.
    Missing stages are listed, not invented.
    """
    import numpy as np

    from rcrid import plots

    r = run.results
    sections: list[Section] = []
    fig = run.figure
    missing = [n for n in ("frf", "experimental", "identification", "synthesis",
                           "discretization", "artifacts", "cosim", "hil")
               if stages.get(n) is None]
    intro = [f"Study {study.name}: {study.study.description or study.plant.kind}; target "
             f"bandwidth {study.design.fbw_hz:g} Hz, sample rate {study.deploy.fs_hz:g} Hz.",
             f"Study hash {study.hash()[:16]}; results schema {r.get('schema_version')}."]
    if missing:
        intro.append("Stages without results in this run: " + ", ".join(missing) + ".")
    against = (r.get("verification") or {}).get("against")
    if against:
        intro.append(f"Deployment {against}.")
    if r.get("true_plant") and r["true_plant"] != "plant model":
        intro.append(f"There is no model of the machine: J(Po, C), the closed-loop checks and "
                     f"the verification use the {r['true_plant']} in place of Po, not the "
                     "machine; J(Po, C_exp) before the identification is the grid value on "
                     "the measured FRF.")
    sections.append(Section("Summary", paragraphs=intro))
    if r.get("verify"):
        sections.append(verification_section(r["verify"]))

    frf_p = stages.frf
    exp_p = stages.experimental
    id_p = stages.identification
    syn_p = stages.synthesis
    if frf_p and id_p:
        frf = frf_p.frf
        f = frf.f_hz
        ms = id_p.selected
        n_in = ms.Fo.shape[2]
        labels = [f"[{i},{j}]" for i in range(ms.Fo.shape[1]) for j in range(n_in)]
        figs = [Figure_(plots.coprime_fit(f, ms.Fo, ms.F_hat, fig("coprime_fit.png"),
                                          labels=labels),
                        f"Shaped coprime-factor data [No; Do] and the fit [N̂; D̂] at nx = "
                        f"{ms.nx} (cf. Fig. 7.4).")]
        if frf.ny == 1 and frf.nu == 1:
            lo, hi = ms.magnitude_bounds()
            Ph = _freq(ms.P_hat, f)[:, 0, 0]
            figs.append(Figure_(plots.model_set_bode(f, frf.H[:, 0, 0], Ph, lo, hi,
                                                     fig("model_set.png")),
                                f"Model set P_RCR({ms.nx}) with γ = {ms.gamma:.4g}: "
                                "per-frequency magnitude range, nominal model and data "
                                "(cf. Fig. 7.5)."))
        else:
            figs.append(Figure_(plots.bode_magnitudes(
                f, {"data": _diag(frf.H), "nominal": _diag(_freq(ms.P_hat, f))},
                fig("model_set.png"), title="diagonal of the plant: data and nominal model"),
                f"Diagonal entries of the data and of P̂({ms.nx})."))
        sections.append(Section("Identification", figures=figs))
        tab = id_p
        rows = [[o["nx"], o["gamma"], o["J_nominal"], o["J_worst_case"], o["J_wc_bound"],
                 o["cost_W"], "selected" if o["nx"] == tab.selected_order else ""]
                for o in tab.orders]
        gam = [o["gamma"] if o["gamma"] is not None else np.nan for o in tab.orders]
        cost = [o["cost_W"] if o["cost_W"] is not None else np.nan for o in tab.orders]
        sec = Section(
            "Order selection",
            paragraphs=[f"φ = {tab.phi:.4g} from α = {study.design.alpha:g} (7.3)-(7.4); "
                        f"selected order n*x = {tab.selected_order}."]
            + [f"Order {k} has no valid model set: {v}" for k, v in tab.failed.items()]
            + ([f"Order selection rule: {tab.order_rule_note}."]
               if tab.order_rule_note else []),
            tables=[Table("Order selection for C_exp (cf. Table 7.2)",
                          ["nx", "γ(nx)", "J(P̂, C_exp)", "J_WC(P_RCR, C_exp)",
                           "J(Po, C_exp) + 2γ", "W(nx)", ""], rows)],
            figures=[Figure_(plots.order_cost([o["nx"] for o in tab.orders], gam, cost,
                                              tab.selected_order, fig("order_cost.png")),
                             "γ(nx) and W(nx) = γ(nx) + φ·nx (cf. Fig. 7.6).")])
        sections.append(sec)
    if syn_p and exp_p and frf_p:
        f = frf_p.frf.f_hz
        Po = frf_p.Po if frf_p.Po is not None else frf_p.frf
        C_exp, C_rp, W = exp_p.C_exp, syn_p.C_rp, exp_p.weights
        Lx, Sx, Tx = _loops(Po, C_exp, f)
        Lr, Sr, Tr = _loops(Po, C_rp, f)
        Ps = W.shaped_plant(_freq(Po, f), f)
        figs = [
            Figure_(plots.bode_magnitudes(f, {"C_exp": _diag(_freq(C_exp, f)),
                                              "C_RP": _diag(_freq(C_rp, f))},
                                          fig("controllers.png"), title="controllers"),
                    "Experimental and robust controllers (cf. Fig. 7.11)."),
            Figure_(plots.bode_magnitudes(f, {"Po C_exp": _diag(Lx), "Po C_RP": _diag(Lr),
                                              "Ps = W2 Po W1": _diag(Ps)},
                                          fig("open_loop.png"), title="open loop",
                                          phase=False, unit_line=True),
                    "Open loops against the shaped plant (cf. Fig. 7.12)."),
            Figure_(plots.nyquist({"Po C_exp": _nyquist_curve(Lx),
                                   "Po C_RP": _nyquist_curve(Lr)}, fig("nyquist.png")),
                    "Nyquist plot (MIMO: det(I + L) − 1) (cf. Fig. 7.13)."),
            Figure_(plots.bode_magnitudes(f, {"S C_exp": _diag(Sx), "S C_RP": _diag(Sr),
                                              "T C_exp": _diag(Tx), "T C_RP": _diag(Tr)},
                                          fig("sensitivities.png"), title="sensitivities",
                                          phase=False),
                    "Sensitivity and complementary sensitivity (cf. Fig. 7.14)."),
        ]
        ex, rob = r.get("experimental", {}), r.get("robust", {})

        def bw(v):
            return ", ".join(f"{x:.4g}" for x in np.atleast_1d(v)) if v is not None else None

        rows = [["C_exp", bw(ex.get("bandwidth_hz")), ex.get("J_true"), ex.get("J_nominal"),
                 ex.get("J_worst_case"), ex.get("order")],
                ["C_RP", bw(rob.get("bandwidth_hz")), rob.get("J_true"), rob.get("J_nominal"),
                 rob.get("J_worst_case"), rob.get("order")]]
        th = r.get("theorem_checks", {})
        paras = [
            f"Robust controller: full order {rob.get('order_full')}, reduced order "
            f"{rob.get('order_reduced')}, {rob.get('dk_iterations')} DK iterations "
            f"(best {rob.get('dk_best_iteration')}, stop: {rob.get('dk_stop_reason')}).",
            f"Theorem checks for C_exp: J_WC = {fmt(th.get('J_WC'))} ≤ J(P̂, C_exp) + γ = "
            f"{fmt(th.get('bound_321'))} ({'holds' if th.get('holds_321') else 'VIOLATED'}); "
            f"≤ J(Po, C_exp) + 2γ = {fmt(th.get('bound_323'))} "
            f"({'holds' if th.get('holds_323') else 'VIOLATED'}).",
        ]
        hist = r.get("dk_history", [])
        sections.append(Section(
            "Robust controller", paragraphs=paras,
            tables=[Table("Performance (cf. Tables 7.3-7.5)",
                          ["controller", "bandwidth [Hz]", "J(Po, C)", "J(P̂, C)",
                           "J_WC(P_RCR, C)", "order"], rows),
                    Table("DK-iteration", ["iteration", "μ_s upper", "μ_s lower", "γ_K",
                                           "D order", "fit rms (log10)", "K order"],
                          [[h["it"], h["mu"], h["mu_lower"], h["gamma_k"], h["d_order"],
                            h["fit_rms_log10"], h["k_order"]] for h in hist])],
            figures=figs))
    g = _guarantees_section(r)
    if g is not None:
        sections.append(g)
    d = r.get("discrete")
    if d:
        sections.append(Section("Discretization", tables=[Table(
            "Discrete controller", ["quantity", "value"],
            [["method", d.get("method")], ["sample rate [Hz]", d.get("fs_hz")],
             ["prewarp [Hz]", d.get("prewarp_hz")],
             ["max relative response error up to fs/4", d.get("max_rel_response_error")],
             [f"closed loop stable (ZOH plant + {d.get('closed_loop_delay_samples', 1)} "
              "sample(s) of delay)", d.get("closed_loop_stable")]])]))
    for name, title in (("cosim", "Co-simulation"), ("hil", "HIL rehearsal")):
        p = stages.get(name)
        if p is None:
            continue
        res = p.result
        summ = r.get(name, {})
        if name == "cosim":
            panels = [("tracking error [m]", {n: res.e[:, i] for i, n in
                                              enumerate(res.ref_names)}),
                      ("actuator [V]", {n: res.v_dac[:, i] for i, n in
                                        enumerate(res.input_names[:6])}),
                      ("saturated", {"channels": res.sat.sum(axis=1).astype(float)})]
            lim = {1: (float(np.min(study.deploy.u_min)), float(np.max(study.deploy.u_max)))}
            png = plots.time_series(res.t, panels, fig("cosim_time.png"), title=title,
                                    limits=lim)
            rows = [[k, v] for k, v in summ.items() if isinstance(v, int | float | str)]
            rows += saturation_rows(summ.get("saturation"))
        else:
            panels = [("sensor [m]", {f"s{i}": res.s[:, i] for i in
                                      range(min(res.s.shape[1], 6))}),
                      ("actuator [V]", {f"v{i}": res.v[:, i] for i in
                                        range(min(res.v.shape[1], 6))})]
            png = plots.time_series(res.t, panels, fig("hil_time.png"), title=title)
            rows = [[k, v] for k, v in summ.items() if isinstance(v, int | float | str)]
        sections.append(Section(title, tables=[Table(title, ["quantity", "value"], rows)],
                                figures=[Figure_(png, f"{title}: time signals.")]))
    return render_report(run.path / "report.html", f"rcrid report: {study.name}", sections,
                         subtitle=f"rcrid {r.get('versions', {}).get('rcrid', '')}")
