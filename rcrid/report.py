"""The self-contained HTML report of a run.

:func:`render_report` assembles sections of paragraphs, tables and figures into one HTML
file. Figures are embedded as base64 data URIs and the page loads nothing from a network,
so it can be mailed to a colleague or opened offline. The page's template is
``templates/report/report.html.j2``.

Examples
--------
>>> fig = Figure_("figures/cost.png", "W(nx)")
>>> sec = Section("Order selection", figures=[fig])
>>> render_report("runs/x/report.html", "three_mass_3p5hz", [sec])  # doctest: +SKIP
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

__all__ = ["Table", "Figure_", "Section", "render_report", "fmt"]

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
                    "rows": [[fmt(c) for c in r] for r in t.rows]} for t in s.tables],
        "figures": [_embed(f) for f in s.figures],
    } for s in sections]
    html = tpl.render(title=title, subtitle=subtitle, sections=secs)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path
