"""Writing the report: HTML and Markdown side by side, figures embedded or linked.

:class:`Doc` appends each piece of the report to both documents; :class:`Figure` is a
written PNG and its caption (embedded as base64 in the HTML, linked in the Markdown);
:func:`template` reads ``templates/report.html`` / ``report.md``.
"""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from string import Template

import pandas as pd

from shapebench.reports.tables import frame_html, frame_markdown

RUN_STYLE_TEXT = {"-": "solid", "--": "dashed", ":": "dotted", "-.": "dash-dot",
                  "(0, (5, 1, 1, 1))": "long dash-dot", "(0, (1, 3))": "sparse dots"}
SECTIONS = (("runs", "Runs: configuration and machine"), ("summary", "Summary"),
            ("figures", "Figures"), ("timings", "Timings"), ("errors", "Errors"),
            ("omitted", "Not included"))


@dataclass
class Figure:
    """A written PNG and its caption. Every figure is shown at full page width (at most
    ``shapebench.reports.figures.PAGE_WIDTH_PX``; a narrower PNG at its own size)."""

    path: Path
    caption: str


def img_tag(fig: Figure) -> str:
    data = base64.b64encode(fig.path.read_bytes()).decode("ascii")
    alt = html.escape(fig.caption)
    return (f'<figure><img alt="{alt}" src="data:image/png;base64,{data}"/>'
            f"<figcaption>{alt}</figcaption></figure>")


def md_img(fig: Figure, fig_dir: Path) -> str:
    rel = fig.path.relative_to(fig_dir).as_posix()
    alt = fig.caption.split(":")[0].replace("[", "(").replace("]", ")")
    svg = f" (SVG: `figures/{rel[:-4]}.svg`)" if fig.path.with_suffix(".svg").is_file() else ""
    return f"\n![{alt}](figures/{rel})\n\n_{fig.caption}_{svg}\n"


def slug(text: str) -> str:
    """A file-name-safe form of a series or dataset name (``"hks + nn"`` -> ``"hks_nn"``)."""
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text).strip("_") or "x"


def template(name: str) -> Template:
    return Template(resources.files("shapebench.reports").joinpath("templates", name)
                    .read_text(encoding="utf-8"))


class Doc:
    """HTML and Markdown written side by side."""

    def __init__(self) -> None:
        self.html: list[str] = []
        self.md: list[str] = []

    def heading(self, level: int, text: str, anchor: str | None = None) -> None:
        ident = f' id="{anchor}"' if anchor else ""
        self.html.append(f"<h{level}{ident}>{html.escape(text)}</h{level}>")
        self.md.append(f"\n{'#' * level} {text}\n\n")

    def para(self, text: str, cls: str = "") -> None:
        attr = f' class="{cls}"' if cls else ""
        self.html.append(f"<p{attr}>{html.escape(text)}</p>")
        self.md.append(f"{text}\n\n")

    def details(self, summary: str, frame: pd.DataFrame) -> None:
        """A table folded away (``<details>``) in both documents."""
        self.html.append(f'<details class="pairs"><summary>{html.escape(summary)}</summary>'
                         f"{frame_html(frame)}</details>")
        self.md.append(f"<details><summary>{summary}</summary>\n\n{frame_markdown(frame)}\n"
                       "</details>\n\n")

    def frame(self, frame: pd.DataFrame, text: bool = False) -> None:
        self.html.append(frame_html(frame, text))
        self.md.append(frame_markdown(frame) + "\n")

    def figure(self, fig: Figure, fig_dir: Path) -> None:
        self.html.append(img_tag(fig))
        self.md.append(md_img(fig, fig_dir))

    def items(self, items: list[str]) -> None:
        """A bulleted list; items starting with "Warning" are emphasised."""
        self.html.append("<ul>" + "".join(
            (f'<li class="warning">{html.escape(n)}</li>' if n.startswith("Warning") else
             f"<li>{html.escape(n)}</li>") for n in items) + "</ul>")
        self.md.append("".join(f"- {'**' + n + '**' if n.startswith('Warning') else n}\n"
                               for n in items) + "\n")
