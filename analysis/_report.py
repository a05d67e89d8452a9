"""A tiny report writer: Markdown with tables and figures, and the same as HTML."""

from __future__ import annotations

import html
import re
from pathlib import Path


class Report:
    def __init__(self, title: str):
        self.title = title
        self.blocks: list[tuple[str, object]] = []

    def h(self, text, level=2):
        self.blocks.append(("h", (level, text)))

    def p(self, text):
        self.blocks.append(("p", text))

    def table(self, header, rows):
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def figure(self, path, caption):
        self.blocks.append(("fig", (Path(path).name, caption)))

    def code(self, text):
        self.blocks.append(("code", text))

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for kind, v in self.blocks:
            if kind == "h":
                out += ["#" * v[0] + " " + v[1], ""]
            elif kind == "p":
                out += [v, ""]
            elif kind == "table":
                head, rows = v
                out.append("| " + " | ".join(map(str, head)) + " |")
                out.append("|" + "---|" * len(head))
                out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
                out.append("")
            elif kind == "fig":
                out += [f"![{v[1]}]({v[0]})", "", f"*{v[1]}*", ""]
            elif kind == "code":
                out += ["```", v, "```", ""]
        return "\n".join(out)

    @staticmethod
    def _inline(text):
        t = html.escape(str(text))
        t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
        return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)

    def html(self) -> str:
        body = [f"<h1>{html.escape(self.title)}</h1>"]
        for kind, v in self.blocks:
            if kind == "h":
                body.append(f"<h{v[0]}>{self._inline(v[1])}</h{v[0]}>")
            elif kind == "p":
                body.append(f"<p>{self._inline(v)}</p>")
            elif kind == "table":
                head, rows = v
                body.append("<table><tr>" + "".join(f"<th>{self._inline(c)}</th>" for c in head) + "</tr>")
                body += ["<tr>" + "".join(f"<td>{self._inline(c)}</td>" for c in r) + "</tr>" for r in rows]
                body.append("</table>")
            elif kind == "fig":
                body.append(f'<figure><img src="{html.escape(v[0])}" style="max-width:100%">'
                            f"<figcaption>{self._inline(v[1])}</figcaption></figure>")
            elif kind == "code":
                body.append(f"<pre>{html.escape(v)}</pre>")
        style = ("body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
                 "table{border-collapse:collapse;font-size:0.85em}td,th{border:1px solid #bbb;padding:3px 6px}"
                 "th{background:#eee}code{background:#f4f4f4}")
        return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>"
                f"<style>{style}</style></head><body>" + "\n".join(body) + "</body></html>\n")

    def write(self, folder, stem="report"):
        folder = Path(folder)
        (folder / f"{stem}.md").write_text(self.markdown(), encoding="utf-8")
        (folder / f"{stem}.html").write_text(self.html(), encoding="utf-8")


def fmt(x, nd=6):
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "**NO**"
    if isinstance(x, float):
        return f"{x:.{nd}g}"
    return str(x)


def save_axes(fig, ax, path, xlabel, ylabel, title=None, legend=True, dpi=110):
    """Label, grid and legend one axes, then save and close its figure (the reports' common ending)."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if legend:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
