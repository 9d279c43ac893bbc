"""report.html: the whole report in one file an engineer can mail on. Figures embedded as base64 PNG,
the CSS inline, no script and no network access; text escaped with html.escape."""

from __future__ import annotations

import base64
from html import escape
from pathlib import Path

from fmuq.report.document import Bullets, Code, Document, FigureRef
from fmuq.report.tables import Table, format_number

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.4; }
h1 { border-bottom: 2px solid #345; padding-bottom: .2em; }
h2 { border-bottom: 1px solid #ccc; margin-top: 1.8em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: 90%; }
th, td { border: 1px solid #bbb; padding: .25em .6em; }
th { background: #eef2f6; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
caption { caption-side: top; text-align: left; font-style: italic; padding-bottom: .3em; }
figure { margin: 1em 0 1.6em; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 90%; color: #555; }
section.warnings { background: #fff6e0; border-left: 4px solid #e0a000; padding: .2em 1em .6em; }
pre { background: #f5f5f5; padding: .8em; overflow-x: auto; font-size: 85%; }
nav ul { columns: 2; }
"""


def _table(t: Table) -> str:
    head = "".join(f"<th>{escape(str(c))}</th>" for c in t.columns)
    rows = []
    for row in t.rows:
        cells = []
        for v in row:
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            cells.append(f"<td class=\"num\">{escape(format_number(v))}</td>" if num
                         else f"<td>{escape(format_number(v))}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    caption = f"<caption>{escape(t.caption)}</caption>" if t.caption else ""
    return f"<table>{caption}<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _figure(f: FigureRef) -> str:
    data = base64.b64encode(Path(f.path).read_bytes()).decode("ascii")
    caption = escape(f.caption or Path(f.path).stem)
    return (f"<figure><img alt=\"{caption}\" src=\"data:image/png;base64,{data}\">"
            f"<figcaption>{caption}</figcaption></figure>")


def _anchor(title: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in title.lower()).strip("-")


def render_html(doc: Document) -> str:
    """The Document as one HTML page (figures read from disk and embedded)."""
    body = [f"<h1>{escape(doc.title)}</h1>", "<nav><ul>"]
    body += [f"<li><a href=\"#{_anchor(s.title)}\">{escape(s.title)}</a></li>" for s in doc.sections if s.level == 2]
    body.append("</ul></nav>")
    for s in doc.sections:
        level = min(max(s.level, 2), 6)
        cls = f" class=\"{escape(s.css_class)}\"" if s.css_class else ""
        body.append(f"<section{cls} id=\"{_anchor(s.title)}\"><h{level}>{escape(s.title)}</h{level}>")
        for item in s.items:
            if isinstance(item, Table):
                body.append(_table(item))
            elif isinstance(item, FigureRef):
                body.append(_figure(item))
            elif isinstance(item, Bullets):
                body.append("<ul>" + "".join(f"<li>{escape(x)}</li>" for x in item.items) + "</ul>"
                            if item.items else "<p>None.</p>")
            elif isinstance(item, Code):
                body.append(f"<pre><code>{escape(item.text)}</code></pre>")
            else:
                body.append(f"<p>{escape(str(item))}</p>")
        body.append("</section>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{escape(doc.title)}</title>"
            f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_html(doc: Document, path: Path) -> Path:
    path = Path(path)
    path.write_text(render_html(doc), encoding="utf-8")
    return path
