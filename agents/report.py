"""The benchmark's HTML report: ``index.html``, one self-contained page.

Everything the page shows is inside it: the CSS, the few lines of JavaScript that sort a table
when a header is clicked, and the images (the H_t figure, one coverage GIF per policy) as
``data:`` URIs, so it opens from disk, from a CI artifact or from an e-mail with no network and no
folder beside it. The only references out of the page are plain links: to the results files next
to it and to the agents' model cards (relative paths, so they work wherever the folder is).
"""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.benchmark_cells import is_checkpoint_name, model_fingerprint, shipped_agents
from agents.benchmark_run import write_atomic
from agents.benchmark_tables import (
    COLUMNS,
    ROBOT_COLUMNS,
    ROBOT_GROUP,
    GroupSummary,
    RobotSummary,
)

_MIME = {".png": "image/png", ".gif": "image/gif"}

_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1d2430;
       margin: 0 auto; padding: 24px 28px 48px; max-width: 1400px; background: #fbfbfd; }
h1 { font-size: 26px; margin: 0 0 4px; } h2 { font-size: 19px; margin: 32px 0 10px; }
h3 { font-size: 16px; margin: 20px 0 6px; }
.meta { color: #5b6473; margin: 0 0 8px; } a { color: #1f5fbf; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; background: #fff;
        box-shadow: 0 0 0 1px #dde1e8; border-radius: 4px; font-size: 14px; }
th, td { padding: 5px 9px; border-bottom: 1px solid #e6e9ef; }
td { white-space: nowrap; }
th { background: #eef1f6; text-align: right; vertical-align: bottom; cursor: pointer;
     user-select: none; }
th:first-child, td:first-child { text-align: left; } td { text-align: right; }
th:hover { background: #e0e6f0; }
th[aria-sort=ascending]::after { content: " ▲"; } th[aria-sort=descending]::after { content: " ▼"; }
tbody tr:nth-child(even) { background: #f7f8fb; }
.scroll { overflow-x: auto; }
.notes { color: #4a5261; font-size: 13px; max-width: 1100px; padding-left: 18px; }
.figure { max-width: 100%; height: auto; background: #fff; box-shadow: 0 0 0 1px #dde1e8; }
.gifs { display: grid; grid-template-columns: repeat(auto-fill, minmax(200px, 1fr)); gap: 12px; }
.gifs figure { margin: 0; background: #fff; padding: 8px; box-shadow: 0 0 0 1px #dde1e8;
               border-radius: 4px; }
.gifs img { width: 100%; height: auto; image-rendering: pixelated; display: block; }
figcaption { font-size: 13px; margin-top: 6px; } .missing { color: #a33; }
code { background: #eef1f6; padding: 0 3px; border-radius: 3px; }
"""

# Sort a table by the clicked column: numbers by value (data-value), "—" (no value) always last.
_JS = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var heads = table.tHead.rows[0].cells;
  Array.prototype.forEach.call(heads, function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("aria-sort") !== "ascending";
      Array.prototype.forEach.call(heads, function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col].dataset.value, y = b.cells[col].dataset.value;
        if (x === "" || y === "") { return (x === "") - (y === ""); }
        var nx = Number(x), ny = Number(y);
        var d = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
        return asc ? d : -d;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def data_uri(path: Path) -> str:
    """The file at ``path`` as a ``data:`` URI (PNG or GIF)."""
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise ValueError(f"cannot inline {path}: only {', '.join(_MIME)} images are supported")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def model_card(policy: str) -> Path | None:
    """The card of an agent: a shipped agent's ``agents/models/<name>.md``, a checkpoint's
    ``.md`` or ``.json`` beside it; None for analytic policies and cardless checkpoints."""
    if policy in shipped_agents():
        from agents.policies import MODELS_DIR
        return MODELS_DIR / f"{policy}.md"
    if is_checkpoint_name(policy):
        base = Path(policy)
        return next((c for c in (base.with_suffix(".md"), base.with_suffix(".json"))
                     if c.is_file() and c != base), None)
    return None


def _link(target: Path, page_dir: Path, text: str) -> str:
    href = Path(os.path.relpath(target.resolve(), page_dir.resolve())).as_posix()
    return f'<a href="{html.escape(href)}">{html.escape(text)}</a>'


def _value(value: float | str | None) -> str:
    return "" if value is None else html.escape(repr(value) if isinstance(value, float) else value)


def _table(summary: GroupSummary | RobotSummary) -> str:
    robots = isinstance(summary, RobotSummary)
    columns = ROBOT_COLUMNS if robots else COLUMNS
    title = f"{ROBOT_GROUP}: real-robot variants against their base scenario" if robots \
        else summary.title
    group = ROBOT_GROUP if robots else summary.group
    head = "".join(f'<th scope="col" title="sort">{html.escape(c)}</th>' for c in columns)
    body = "\n".join(
        "<tr>" + "".join(f'<td data-value="{_value(v)}">{html.escape(t)}</td>'
                         for t, v in zip(line.texts, line.values, strict=True)) + "</tr>"
        for line in summary.lines)
    return (f'<h2>{html.escape(title)}</h2>\n<div class="scroll">'
            f'<table class="sortable" data-group="{html.escape(group)}">'
            f"<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody></table></div>")


def _gif_caption(policy: str, rows: Sequence[Mapping[str, Any]], page_dir: Path) -> str:
    row = next((r for r in rows if r["policy"] == policy and r["scenario"] == "paper"), None)
    text = f"<b>{html.escape(policy)}</b>"
    if row is not None:
        text += f" · seed {row['seed']} · H̄_t = {row['mean_time_cost']:.0f}"
    card = model_card(policy)
    if card is not None:
        text += " · " + _link(card, page_dir, "model card")
    return text


def render_report(rows: Sequence[Mapping[str, Any]],
                  summaries: Sequence[GroupSummary | RobotSummary],
                  notes: Sequence[str], page_dir: Path, *, figures: Mapping[str, Path],
                  gifs: Mapping[str, Path | None], files: Mapping[str, Path]) -> str:
    """The page's HTML: ``figures`` {caption: PNG}, ``gifs`` {policy: GIF or None when it could
    not be recorded}, ``files`` {label: results file} linked from the page."""
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    seeds = sorted({r["seed"] for r in rows})
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        "<title>tocc benchmark</title>", f"<style>{_CSS}</style></head><body>",
        "<h1>tocc benchmark</h1>",
        (f'<p class="meta">{len(rows)} episode(s): {len(policies)} policies × {len(scenarios)} '
         f"scenario variant(s) × {len(seeds)} start seed(s). Lower H_t is better. Click a column "
         "header to sort.</p>"),
        '<p class="meta">Files: ' + " · ".join(_link(p, page_dir, label)
                                               for label, p in files.items()) + "</p>",
    ]
    parts += [_table(s) for s in summaries]
    parts.append('<ul class="notes">' + "".join(f"<li>{html.escape(n)}</li>" for n in notes)
                 + "</ul>")
    for caption, path in figures.items():
        parts += [f"<h2>{html.escape(caption)}</h2>",
                  f'<img class="figure" alt="{html.escape(caption)}" src="{data_uri(path)}">']
    if gifs:
        parts += ["<h2>Coverage on the paper scenario, same start for every policy</h2>",
                  ('<p class="meta">Risk density (shade), generalized Voronoi cells, robots '
                   "(coloured by top speed) and their centroids, frames spaced evenly over the "
                   "accident-free episode of the first start seed.</p>"), '<div class="gifs">']
        for policy, gif in gifs.items():
            image = (f'<img alt="coverage by {html.escape(policy)}" src="{data_uri(gif)}">'
                     if gif is not None else '<p class="missing">GIF could not be recorded</p>')
            parts.append(f"<figure>{image}<figcaption>{_gif_caption(policy, rows, page_dir)}"
                         "</figcaption></figure>")
        parts.append("</div>")
    agents = [p for p in policies if model_card(p) is not None or is_checkpoint_name(p)]
    if agents:
        parts.append("<h2>Model cards</h2><ul>")
        for policy in agents:
            card = model_card(policy)
            kind = "checkpoint" if is_checkpoint_name(policy) else "shipped agent"
            link = _link(card, page_dir, card.name) if card is not None else "no card"
            parts.append(f"<li><code>{html.escape(policy)}</code> ({kind}, fingerprint "
                         f"<code>{model_fingerprint(policy)}</code>): {link}</li>")
        parts.append("</ul>")
    parts += [f"<script>{_JS}</script>", "</body></html>", ""]
    return "\n".join(parts)


def write_report(path: Path, rows: Sequence[Mapping[str, Any]],
                 summaries: Sequence[GroupSummary | RobotSummary],
                 notes: Sequence[str], *, figures: Mapping[str, Path],
                 gifs: Mapping[str, Path | None], files: Mapping[str, Path]) -> Path:
    """Write the page (see :func:`render_report`) to ``path`` atomically; return the path."""
    write_atomic(path, render_report(rows, summaries, notes, path.parent, figures=figures,
                                     gifs=gifs, files=files))
    return path
