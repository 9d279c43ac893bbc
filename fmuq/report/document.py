"""The report as content (sections of text, lists, tables, figures, code), rendered as Markdown here and as
one self-contained HTML file by fmuq.report.html: both say the same thing because they read the same
Document."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

from fmuq.report.tables import Table


@dataclass
class FigureRef:
    """A PNG written by the report, with the caption both renderings show."""
    path: Path
    caption: str = ""


@dataclass
class Code:
    text: str
    language: str = ""


@dataclass
class Bullets:
    items: list[str]


Item = Union[str, Bullets, Table, FigureRef, Code]


@dataclass
class Section:
    title: str
    items: list[Item] = field(default_factory=list)
    level: int = 2
    css_class: str = ""          # e.g. "warnings": the HTML highlights it

    def add(self, *items: Item) -> "Section":
        self.items.extend(items)
        return self


@dataclass
class Document:
    title: str
    sections: list[Section] = field(default_factory=list)

    def section(self, title: str, level: int = 2, css_class: str = "") -> Section:
        s = Section(title, level=level, css_class=css_class)
        self.sections.append(s)
        return s

    def figures(self) -> list[FigureRef]:
        return [i for s in self.sections for i in s.items if isinstance(i, FigureRef)]

    def tables(self) -> list[Table]:
        return [i for s in self.sections for i in s.items if isinstance(i, Table)]


def render_markdown(doc: Document, outdir: Path) -> str:
    """summary.md: figures linked relative to outdir, tables inline."""
    out = [f"# {doc.title}"]
    for s in doc.sections:
        out += ["", "#" * s.level + " " + s.title]
        for item in s.items:
            out.append("")
            if isinstance(item, Table):
                if item.caption:
                    out += [f"*{item.caption}*", ""]
                out.append(item.markdown().rstrip("\n"))
            elif isinstance(item, FigureRef):
                rel = Path(item.path).resolve().relative_to(Path(outdir).resolve()).as_posix() \
                    if Path(item.path).resolve().is_relative_to(Path(outdir).resolve()) else str(item.path)
                out.append(f"![{item.caption or Path(item.path).stem}]({rel})")
            elif isinstance(item, Bullets):
                out += [f"- {x}" for x in item.items] or ["None."]
            elif isinstance(item, Code):
                out += [f"```{item.language}", item.text, "```"]
            else:
                out.append(str(item))
    return "\n".join(out) + "\n"
