"""Griffe extension for the API reference: the package's docstrings use a few reStructuredText
forms; this turns them into the Markdown that mkdocstrings renders, at build time only (the
sources stay as they are).

- roles (``:class:`~tocc_env.scenario.Scenario```, ``:func:`partition```, ``:meth:`step```):
  a cross-reference to the object, resolved in the docstring's own scope; a link where the object
  is on the site, plain code where it is not (private helpers);
- RST simple tables (``===`` borders) become Markdown tables;
- a ``Fields:`` section (dataclasses) is read as Google style's ``Attributes:``;
- runs of ``>>>`` lines become ``pycon`` code blocks.
"""

from __future__ import annotations

import html
import re
import sys
from pathlib import Path

import griffe

sys.path.insert(0, str(Path(__file__).parent))
from generated import rst_simple_table

ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):`(~?)([\w.]+)(\(\))?`")
BORDER = re.compile(r"^( *)=+( +=+)+ *$")


def _resolve(obj: griffe.Object, name: str) -> str | None:
    if name.split(".")[0] in ("tocc_env", "baselines", "agents"):
        return name
    scope: griffe.Object | None = obj
    while scope is not None:
        try:
            return scope.resolve(name)
        except (griffe.NameResolutionError, griffe.AliasResolutionError, KeyError):
            scope = scope.parent
    return None


def _roles(text: str, obj: griffe.Object) -> str:
    def link(m: re.Match) -> str:
        tilde, name, call = m.groups()
        shown = (name.rsplit(".", 1)[-1] if tilde else name) + (call or "")
        target = _resolve(obj, name)
        code = f"<code>{html.escape(shown)}</code>"
        if target is None:
            return code
        return f'<autoref identifier="{html.escape(target)}" optional>{code}</autoref>'

    return ROLE.sub(link, text)


def _tables(text: str) -> str:
    lines = text.splitlines()
    out, i = [], 0
    while i < len(lines):
        m = BORDER.match(lines[i])
        ends = [j for j in range(i + 1, len(lines)) if BORDER.match(lines[j])][:2]
        if m and len(ends) == 2:
            indent = m.group(1)
            header, *rows = rst_simple_table("\n".join(lines[i:ends[1] + 1]))
            out += ["", indent + "| " + " | ".join(header) + " |",
                    indent + "|---" * len(header) + "|"]
            out += [indent + "| " + " | ".join(r) + " |" for r in rows]
            out.append("")
            i = ends[1] + 1
            continue
        out.append(lines[i])
        i += 1
    return "\n".join(out)


def _doctests(text: str) -> str:
    out: list[str] = []
    inside = False
    for line in text.splitlines():
        prompt = line.lstrip().startswith((">>>", "..."))
        if prompt and not inside:
            out += ["```pycon"]
            inside = True
        elif inside and not line.strip():
            out += ["```"]
            inside = False
        out.append(line)
    if inside:
        out.append("```")
    return "\n".join(out)


class RstToMarkdown(griffe.Extension):
    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        seen: set[int] = set()

        def visit(obj: griffe.Object) -> None:
            if id(obj) in seen:
                return
            seen.add(id(obj))
            if obj.docstring is not None:
                text = obj.docstring.value
                text = re.sub(r"^Fields:$", "Attributes:", text, flags=re.MULTILINE)
                text = _doctests(_tables(text))
                obj.docstring.value = _roles(text, obj)
            for member in obj.members.values():
                if not member.is_alias:
                    visit(member)

        visit(pkg)
