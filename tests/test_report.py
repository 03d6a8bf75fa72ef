"""The benchmark's ``index.html``: self-contained, and checked in a real headless Chromium
(``tests/_browser.py``; without it the browser tests are skipped, saying how to install it).
"""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path

import pytest
from _browser import CHROMIUM, IMAGE_SIZES, DevTools, needs_chromium

from agents import benchmark_gifs
from agents.benchmark_cells import shipped_agents
from agents.cli import main

POLICIES = ["still", "greedy", *shipped_agents()[:1]]
TINY = ["benchmark", "--policies", *POLICIES, "--scenarios", "paper", "randomized-10000",
        "--seeds", "0", "1", "--accident-rate", "0", "--workers", "1", "--horizon", "0.5"]


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bench")
    assert main([*TINY, "--out", str(out)]) == 0
    return out / "index.html"


class _Tags(HTMLParser):
    """Every start tag's (name, attributes)."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def _tags(page: Path) -> list[tuple[str, dict[str, str | None]]]:
    parser = _Tags()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser.tags


def test_page_is_self_contained(report):
    tags = _tags(report)
    sources = [a["src"] for t, a in tags if "src" in a]
    assert len(sources) == 1 + len(POLICIES)   # the H_t figure and one GIF per policy
    assert all(s.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for s in sources)
    assert not [t for t, a in tags if t in ("link", "iframe", "object", "embed")]
    assert not [t for t, a in tags if t == "script" and "src" in a]
    hrefs = [a["href"] for t, a in tags if t == "a"]
    assert hrefs and not [h for h in hrefs if re.match(r"[a-z]+:", h)]   # relative links only
    for href in hrefs:   # results files and model cards, reachable from the page's folder
        assert (report.parent / href).is_file(), href
    cards = [h for h in hrefs if h.endswith(".md") and h != "table.md"]
    assert len(cards) == 2 * (len(POLICIES) - 2)   # each agent's: in its caption and the list


def test_gifs_are_reused_and_redone_when_the_config_changes(report, monkeypatch):
    out = report.parent
    before = sorted(p.name for p in (out / "gifs").iterdir())
    assert len(before) == len(POLICIES)
    recorded = []
    real = benchmark_gifs.record_gif

    def counting(job):
        recorded.append(job[0].policy)
        return real(job)

    monkeypatch.setattr(benchmark_gifs, "record_gif", counting)
    assert main([*TINY, "--out", str(out)]) == 0
    assert recorded == [] and sorted(p.name for p in (out / "gifs").iterdir()) == before
    assert main([*TINY, "--out", str(out), "--policies", "still", "--horizon", "0.3"]) == 0
    assert recorded == ["still"]
    # The folder holds the GIFs of the latest report only: the stale ones are gone.
    assert len(list((out / "gifs").iterdir())) == 1
    assert main([*TINY, "--out", str(out)]) == 0   # back to the module's report for the next tests
    assert sorted(recorded) == sorted(["still", *POLICIES])


@pytest.fixture(scope="module")
def browser(report, tmp_path_factory):
    devtools = DevTools(CHROMIUM, tmp_path_factory.mktemp("chromium-profile"))
    try:
        devtools.open(report.resolve().as_uri())
        yield devtools
    finally:
        devtools.close()


_COLUMN = """Array.from(document.querySelectorAll("table.sortable")).map(t =>
    Array.from(t.tBodies[0].rows).map(r => r.cells[%d].dataset.value))"""


@needs_chromium
def test_page_loads_in_chromium_without_errors_or_network(browser):
    assert browser.evaluate("document.readyState") == "complete"
    assert browser.errors() == []
    urls = [e["params"]["request"]["url"] for e in browser.events
            if e.get("method") == "Network.requestWillBeSent"]
    assert urls and all(u.startswith(("file:", "data:")) for u in urls), urls


@needs_chromium
def test_table_has_a_row_per_policy(browser):
    tables = browser.evaluate(_COLUMN % 0)
    assert len(tables) == 2   # the paper group and the held-out group
    for labels in tables:
        assert labels == POLICIES


@needs_chromium
def test_every_image_decodes(browser):
    sizes = browser.evaluate(IMAGE_SIZES)
    assert len(sizes) == 1 + len(POLICIES)
    assert all(w > 0 and h > 0 for w, h in sizes), sizes


@needs_chromium
def test_clicking_a_header_sorts_the_table(browser):
    column = 3   # H̄_t: "still" (first as written) has the highest, so the order must change
    header = f'document.querySelector("table.sortable").tHead.rows[0].cells[{column}]'
    original = browser.evaluate(_COLUMN % 0)[0]
    browser.evaluate(f"{header}.click()")
    values = [float(v) for v in browser.evaluate(_COLUMN % column)[0]]
    assert values == sorted(values)
    assert browser.evaluate(_COLUMN % 0)[0] != original
    assert browser.evaluate(f'{header}.getAttribute("aria-sort")') == "ascending"
    browser.evaluate(f"{header}.click()")
    assert [float(v) for v in browser.evaluate(_COLUMN % column)[0]] == sorted(values, reverse=True)
    assert browser.errors() == []
