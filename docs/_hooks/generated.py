"""mkdocs hook: tables generated from the code at build time, so the pages cannot drift from it.

A page asks for one with an HTML comment on a line of its own:

- ``<!-- generated: observation-table -->``: every entry of
  :class:`tocc_env.observation.ObservationLayout`, from its docstring's table, checked name by
  name against ``ObservationLayout().slices`` (the build fails if an entry is missing from either),
  with the index ranges of the default layout and of a layout with every option on;
- ``<!-- generated: scenario-fields -->``: every field of :class:`tocc_env.Scenario` with its
  default and its description from the class docstring (the build fails on an undocumented field);
- ``<!-- generated: parameters CLASS -->``: the constructor's parameters of CLASS (a dotted
  path), their defaults from its signature and their meaning from the ``## Arguments`` list of
  its docstring (the build fails on a parameter the list does not describe);
- ``<!-- generated: benchmark-row NAME -->``: policy NAME's rows of the benchmark table
  ``docs/figures/benchmark/table.md`` (written by ``tocc benchmark``), one per group.

An unknown marker, or a marker that produces nothing, fails the build.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path

MARKER = re.compile(r"^<!-- generated: ([a-z-]+)(?: ([\w.-]+))? -->$", re.MULTILINE)
ROOT = Path(__file__).resolve().parents[2]


def rst_simple_table(text: str) -> list[list[str]]:
    """The rows of the first RST simple table (``===`` borders) in ``text``: the header row, then
    one list of cells per row, continuation lines (blank first cell) joined to the row above."""
    lines = inspect.cleandoc(text).splitlines()
    borders = [i for i, line in enumerate(lines) if re.fullmatch(r"=+( +=+)+ *", line)]
    if len(borders) < 3:
        raise ValueError("no RST simple table (three '===' border lines) in the docstring")
    top, mid, bottom = borders[:3]
    spans = [m.span() for m in re.finditer(r"=+", lines[top])]

    def cells(line: str) -> list[str]:
        out = []
        for k, (a, _) in enumerate(spans):
            b = spans[k + 1][0] if k + 1 < len(spans) else len(line)
            out.append(line[a:b].strip())
        return out

    header = cells(lines[top + 1])
    rows: list[list[str]] = []
    for line in lines[mid + 1:bottom]:
        if not line.strip():
            continue
        row = cells(line)
        if row[0] or not rows:
            rows.append(row)
        else:
            rows[-1] = [f"{old} {new}".strip() for old, new in zip(rows[-1], row)]
    return [header, *rows]


def _span(s: slice) -> str:
    if s.stop == s.start:
        return "—"
    return str(s.start) if s.stop == s.start + 1 else f"{s.start}–{s.stop - 1}"


def observation_table() -> str:
    from tocc_env.observation import ObservationLayout

    header, *rows = rst_simple_table(ObservationLayout.__doc__)
    default = ObservationLayout()
    # Every option on: each boolean field True, each other size field 5 (n_neighbors stays 4).
    options = {f.name: (True if isinstance(f.default, bool) else 5)
               for f in dataclasses.fields(ObservationLayout) if f.init and f.name != "n_neighbors"}
    full = ObservationLayout(**options)
    shown = ", ".join(f"{k}={v}" for k, v in options.items())
    documented = [r[0].strip("`") for r in rows]
    if documented != list(default.slices):
        raise ValueError(f"ObservationLayout's docstring table lists {documented}, but the layout "
                         f"has {list(default.slices)}: document every entry, in order")
    out = [(f"| {header[0]} | {header[1]} | indices, default layout (D = {default.size}) | "
            f"indices, `ObservationLayout({shown})` (D = {full.size}) | {header[2]} |"),
           "|---|---|---|---|---|"]
    for (name, size, value), key in zip(rows, documented):
        out.append(f"| {name} | {size} | {_span(default.slices[key])} | {_span(full.slices[key])} "
                   f"| {value} |")
    return "\n".join(out)


def _docstring_fields(doc: str, section: str) -> dict[str, str]:
    """``name: text`` entries of a Google-style section (continuation lines joined)."""
    lines = inspect.cleandoc(doc).splitlines()
    start = lines.index(f"{section}:")
    entries: dict[str, str] = {}
    name = None
    for line in lines[start + 1:]:
        if line and not line.startswith(" "):
            break
        m = re.match(r"^ {4}(\w+): (.*)$", line)
        if m:
            name = m.group(1)
            entries[name] = m.group(2)
        elif name and line.strip():
            entries[name] += " " + line.strip()
    return entries


def scenario_fields() -> str:
    from tocc_env.scenario import Scenario

    described = _docstring_fields(Scenario.__doc__, "Fields")
    out = ["| field | default | meaning |", "|---|---|---|"]
    for f in dataclasses.fields(Scenario):
        if not f.init:
            continue
        if f.name not in described:
            raise ValueError(f"Scenario field {f.name!r} is not described in the class docstring")
        default = ("required" if f.default is dataclasses.MISSING and f.default_factory is
                   dataclasses.MISSING else f"`{f.default!r}`")
        out.append(f"| `{f.name}` | {default} | {described[f.name]} |")
    extra = set(described) - {f.name for f in dataclasses.fields(Scenario)}
    if extra:
        raise ValueError(f"Scenario's docstring describes fields it does not have: {sorted(extra)}")
    return "\n".join(out)


# The benchmark table's columns shown beside each policy (the full table has them all).
BENCHMARK_COLUMNS = ("period s", "H̄_t", "H_t end", "RMS resp. s", "effort m/s",
                     "H̄_t / fixed_time", "greedy → planner gap closed", "resp. mean s",
                     "resp. p95 s")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def benchmark_rows(policy: str) -> str:
    table = (ROOT / "docs" / "figures" / "benchmark" / "table.md").read_text(encoding="utf-8")
    out, header, group = [], None, None
    for line in table.splitlines():
        if line.startswith("## "):
            group = line[3:].split(":")[0]
        elif line.startswith("| policy |"):
            header = _cells(line)
            missing = [c for c in BENCHMARK_COLUMNS if c not in header]
            if missing:
                raise ValueError(f"the benchmark table has no column(s) {missing}")
        elif line.startswith("|") and not line.startswith("|---") and group and header:
            cells = dict(zip(header, _cells(line)))
            if cells["policy"] == policy or cells["policy"].startswith(policy + " "):
                if not out:
                    out = ["| group | " + " | ".join(BENCHMARK_COLUMNS) + " |",
                           "|---" + "|---:" * len(BENCHMARK_COLUMNS) + "|"]
                out.append(f"| {group} | " + " | ".join(cells[c] for c in BENCHMARK_COLUMNS)
                           + " |")
    if not out:
        raise ValueError(f"no row for policy {policy!r} in docs/figures/benchmark/table.md")
    return "\n".join(out)


def _arguments(doc: str) -> dict[str, str]:
    """``- ``name``, ``other``: text`` bullets of a ``## Arguments`` section → name: text."""
    lines = inspect.cleandoc(doc).splitlines()
    start = lines.index("## Arguments")
    out: dict[str, str] = {}
    names: list[str] = []
    for line in lines[start + 1:]:
        if line.startswith("## ") or (not line.strip() and out):
            break
        m = re.match(r"^- (``.+?``):(?: (.*))?$", line)
        if m:
            names = re.findall(r"``(\w+)``", m.group(1))
            if "…" in m.group(1):   # ``k1`` … ``k4``: the bullet as written, for **kwargs
                out["…"] = m.group(1).replace("``", "")
            for name in names:
                out[name] = m.group(2) or ""
        elif names and line.strip():
            for name in names:
                out[name] = (out[name] + " " + line.strip()).strip()
    return out


def parameters(path: str) -> str:
    import importlib

    module, _, name = path.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    described = _arguments(cls.__doc__)
    out = ["| parameter | default | meaning |", "|---|---|---|"]
    for p in list(inspect.signature(cls).parameters.values()):
        if p.kind is p.VAR_KEYWORD:
            # **gains and the like: the bullet that names what the signature does not.
            extra = [n for n in described if n != "…" and n not in inspect.signature(cls).parameters]
            if not extra:
                raise ValueError(f"{path}: **{p.name} is not described under ## Arguments")
            label = described.get("…", ", ".join(extra))
            out.append(f"| `{label}` (`**{p.name}`) | | {described[extra[0]]} |")
            continue
        if p.name not in described:
            raise ValueError(f"{path}: parameter {p.name!r} is not described under ## Arguments")
        default = "required" if p.default is p.empty else f"`{p.default!r}`"
        out.append(f"| `{p.name}` | {default} | {described[p.name]} |")
    return "\n".join(out)


def generate(kind: str, arg: str | None) -> str:
    if kind == "observation-table":
        return observation_table()
    if kind == "scenario-fields":
        return scenario_fields()
    if kind == "parameters" and arg:
        return parameters(arg)
    if kind == "benchmark-row" and arg:
        return benchmark_rows(arg)
    raise ValueError(f"unknown generated block {kind!r} {arg or ''}")


ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):`~?(?:[\w]+\.)*?([\w.]+)`")


def on_page_markdown(markdown: str, page, config, files) -> str:
    def replace(m: re.Match) -> str:
        try:
            return ROLE.sub(r"`\1`", generate(m.group(1), m.group(2)))
        except Exception as exc:   # the page that asked, in the message that fails the build
            raise RuntimeError(f"{page.file.src_uri}: {m.group(0)}: {exc}") from exc

    return MARKER.sub(replace, markdown)
