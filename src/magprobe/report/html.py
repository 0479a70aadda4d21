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


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "(" + ", ".join(_fmt(x) for x in np.asarray(v, dtype=object).ravel()) + ")"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return str(v)
        a = abs(v)
        return f"{v:.4g}" if (a == 0 or 1e-3 <= a < 1e5) else f"{v:.3e}"
    return html.escape(str(v))


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;
margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}
h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;font-size:.9em;margin:1em 0}
td,th{border:1px solid #ddd;padding:.3em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.num{font-family:ui-monospace,Menlo,monospace}
figure{display:inline-block;margin:.5em;vertical-align:top}
figcaption{font-size:.85em;color:#555;max-width:520px}
img{max-width:520px;border:1px solid #eee}.note{color:#555;font-size:.9em}
"""


def write_report(out_dir, title, metrics: dict, sections: list, intro="") -> Path:
    """Write ``index.html`` into ``out_dir``.

    Parameters
    ----------
    metrics : dict
        Flat ``key -> {"value", "unit", "seed"?, "true"?, "stderr"?, "note"?}``.
    sections : list of dict
        ``{"title", "text", "figures": [(Figure, caption), ...]}``; pre-rendered
        images may come as ``"images": [(data_uri, caption), ...]``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for key, m in metrics.items():
        rows.append(
            "<tr><td><code>{}</code></td><td class=num>{}</td><td class=num>{}</td>"
            "<td class=num>{}</td><td>{}</td><td>{}</td></tr>".format(
                html.escape(key), _fmt(m.get("value")), _fmt(m.get("true")),
                _fmt(m.get("seed")), html.escape(str(m.get("unit", ""))),
                html.escape(str(m.get("note", "")))))
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>", f"<p class=note>{intro}</p>",
             "<h2>Headline numbers</h2><table><tr><th>metric</th><th>magprobe (twin)</th>"
             "<th>twin truth</th><th>seed (dissertation)</th><th>unit</th><th>note</th></tr>",
             *rows, "</table>"]
    for sec in sections:
        parts.append(f"<h2>{html.escape(sec['title'])}</h2>")
        if sec.get("text"):
            parts.append(f"<p>{sec['text']}</p>")
        images = list(sec.get("images", []))
        images += [(figure_to_data_uri(f), c) for f, c in sec.get("figures", [])]
        for uri, caption in images:
            parts.append(f"<figure><img src='{uri}' alt='{html.escape(caption)}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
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
