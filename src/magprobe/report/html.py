"""A self-contained HTML report: figures embedded as PNG data URIs, and a table of
every headline number next to the seed's."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from ..results import to_jsonable


def figure_to_data_uri(fig, dpi=110) -> str:
    """PNG data URI of a matplotlib figure (a pyplot-managed figure is also closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    import sys
    if "matplotlib.pyplot" in sys.modules:      # only figures made through pyplot need it
        sys.modules["matplotlib.pyplot"].close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def format_number(v, digits=3) -> str:
    """A number for people: ``digits`` significant digits, no float noise.

    Integers print whole; floats with ``digits`` significant digits (scientific notation
    ``1.23×10⁻⁸`` outside 10⁻³…10⁵); booleans as yes/no; lists, tuples, arrays as
    ``(a, b, c)``; dicts as ``key: value`` pairs; ``None`` as an em dash.  Plain text
    (HTML-escaped by the caller where needed).
    """
    if v is None:
        return "—"
    if isinstance(v, dict):
        return "; ".join(f"{k}: {format_number(x, digits)}" for k, x in v.items())
    if isinstance(v, (list, tuple, np.ndarray)):
        return "(" + ", ".join(format_number(x, digits)
                               for x in np.asarray(v, dtype=object).ravel()) + ")"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not np.isfinite(v):
            return "NaN" if np.isnan(v) else ("∞" if v > 0 else "−∞")
        if v == 0:
            return "0"
        if 1e-3 <= abs(v) < 1e5:
            out = f"{v:#.{digits}g}"
            return out.rstrip("0").rstrip(".") if "." in out else out
        mant, exp = f"{v:.{digits - 1}e}".split("e")
        mant = mant.rstrip("0").rstrip(".") if "." in mant else mant
        sup = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
        return f"{mant}×10{str(int(exp)).translate(sup)}"
    return str(v)


def format_quantity(v, unit="", digits=3) -> str:
    """:func:`format_number` followed by the unit (``"—"`` alone for a missing value)."""
    text = format_number(v, digits)
    if v is None or not unit or unit == "1":
        return text
    return f"{text} {unit}"


def _fmt(v) -> str:
    return html.escape(format_number(v))


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1400px;
margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}
h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;font-size:.9em;margin:1em 0}
td,th{border:1px solid #ddd;padding:.3em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.num{font-family:ui-monospace,Menlo,monospace;white-space:nowrap}
figure{display:block;margin:1em 0}
figcaption{font-size:.9em;color:#555}
figure a{display:block}
img{display:block;width:100%;height:auto;border:1px solid #eee;cursor:zoom-in}
img.small{width:auto;max-width:100%}
.note{color:#555;font-size:.9em}dl.defs dt{font-weight:600;margin-top:.5em}
"""


def _metric_row(key, m) -> str:
    unit = str(m.get("unit", "")) or "1"
    seed = m.get("seed")
    if seed is not None:
        seed_cell = _fmt(seed)
    else:
        seed_cell = f"<i>{html.escape(str(m.get('seed_note', 'not in the seed')))}</i>"
    value = _fmt(m.get("value"))
    if m.get("stderr") is not None:
        value += " ± " + _fmt(m["stderr"])
    return ("<tr><td><code>{}</code></td><td class=num>{}</td><td class=num>{}</td>"
            "<td class=num>{}</td><td>{}</td><td>{}</td></tr>".format(
                html.escape(key), value, _fmt(m.get("true")), seed_cell,
                html.escape(unit), html.escape(str(m.get("note", "")))))


def _figure_html(uri, caption, design_width=None) -> str:
    """A figure at the full content width (never above its design width), linked to the
    full-size image (a plain link to the embedded PNG: no script, nothing external)."""
    style = f" style='max-width:{int(design_width)}px'" if design_width else ""
    width = f" data-design-width='{int(design_width)}'" if design_width else ""
    alt = html.escape(caption)
    return (f"<figure><a href='{uri}' target='_blank' title='open full size'>"
            f"<img src='{uri}' alt='{alt}'{width}{style}></a>"
            f"<figcaption>{alt} <span class=note>(click to open full size)</span>"
            f"</figcaption></figure>")


def _png_width(uri) -> int | None:
    """Pixel width of a PNG data URI (its IHDR), None for anything else."""
    prefix = "data:image/png;base64,"
    if not uri.startswith(prefix):
        return None
    head = base64.b64decode(uri[len(prefix):len(prefix) + 44])
    return int.from_bytes(head[16:20], "big") if head[12:16] == b"IHDR" else None


def write_report(out_dir, title, metrics: dict, sections: list, intro="",
                 definitions=None) -> Path:
    """Write ``index.html`` into ``out_dir``.

    Parameters
    ----------
    metrics : dict
        Flat ``key -> {"value", "unit", "seed"?, "seed_note"?, "true"?, "stderr"?,
        "note"?}``; a metric without ``seed`` shows its ``seed_note`` (why the seed has
        no value) in the seed column.
    sections : list of dict
        ``{"title", "text", "figures": [(Figure, caption), ...]}``; pre-rendered
        images may come as ``"images": [(data_uri, caption), ...]``.
    definitions : dict, optional
        ``quantity -> HTML text``: how the seed and the twin define each compared
        quantity, listed once under the table.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [_metric_row(key, m) for key, m in metrics.items()]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>", f"<p class=note>{intro}</p>",
             "<h2>Headline numbers</h2><table><tr><th>metric</th><th>magprobe (twin)</th>"
             "<th>twin truth</th><th>seed (dissertation) or why none</th><th>unit</th>"
             "<th>note</th></tr>", *rows, "</table>"]
    if definitions:
        parts.append("<h3>Definitions of the compared quantities</h3><dl class=defs>")
        for name, text in definitions.items():
            parts.append(f"<dt>{html.escape(name)}</dt><dd>{text}</dd>")
        parts.append("</dl>")
    for sec in sections:
        parts.append(f"<h2>{html.escape(sec['title'])}</h2>")
        if sec.get("text"):
            parts.append(f"<p>{sec['text']}</p>")
        images = list(sec.get("images", []))
        images += [(figure_to_data_uri(f), c) for f, c in sec.get("figures", [])]
        for uri, caption in images:
            parts.append(_figure_html(uri, caption, _png_width(uri)))
    parts.append("</body></html>")
    path = out / "index.html"
    from ..results import write_text_atomic
    write_text_atomic(path, "\n".join(parts))
    return path


def write_metrics(out_dir, metrics: dict) -> Path:
    """Write ``metrics.json`` (stable keys, plain JSON; non-finite numbers as null)."""
    path = Path(out_dir) / "metrics.json"
    from ..results import write_text_atomic
    write_text_atomic(path, json.dumps(to_jsonable(metrics, "metrics", nan_as_none=True),
                                       indent=2, sort_keys=True) + "\n")
    return path
