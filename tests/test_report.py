"""The benchmark's ``index.html``: self-contained, and checked in a real headless Chromium.

The browser is Debian's ``chromium`` package (``apt-get install chromium``), driven over the
DevTools protocol on a pipe (``--remote-debugging-pipe``): no driver, no websocket package and
no browser download. Without it the browser tests are skipped, saying how to install it.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import select
import shutil
import signal
import time
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from agents import benchmark_gifs
from agents.benchmark_cells import shipped_agents
from agents.cli import main

POLICIES = ["still", "greedy", *shipped_agents()[:1]]
TINY = ["benchmark", "--policies", *POLICIES, "--scenarios", "paper", "randomized-10000",
        "--seeds", "0", "1", "--accident-rate", "0", "--workers", "1", "--horizon", "0.5"]
CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium: install Debian's browser with "
    "`apt-get update && apt-get install -y chromium` to run the page checks in a real browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe"]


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


class DevTools:
    """A headless Chromium driven over the DevTools protocol on a pipe (fds 3 and 4, messages
    ended by NUL), recording every event it sends."""

    def __init__(self, binary: str, profile: Path) -> None:
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # posix_spawn, not Popen(preexec_fn=...): numba's and torch's threads make a Python
        # callback between fork and exec unsafe. The ends are first moved above 4 so that placing
        # them on fds 3 and 4 cannot overwrite one with the other.
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_browser_r, from_browser_w)]
        argv = [binary, *FLAGS, f"--user-data-dir={profile}", "about:blank"]
        devnull = os.open(os.devnull, os.O_WRONLY)
        self._pid = os.posix_spawn(binary, argv, os.environ, file_actions=[
            (os.POSIX_SPAWN_DUP2, high[0], 3), (os.POSIX_SPAWN_DUP2, high[1], 4),
            (os.POSIX_SPAWN_DUP2, devnull, 1), (os.POSIX_SPAWN_DUP2, devnull, 2)])
        for fd in (to_browser_r, from_browser_w, *high, devnull):
            os.close(fd)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []
        self.session = ""

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            ready, _, _ = select.select([self._from_browser], [], [], max(0.0, deadline - time.monotonic()))
            chunk = os.read(self._from_browser, 1 << 16) if ready else b""
            if not chunk:
                raise TimeoutError("chromium sent nothing in time (or exited)")
            self._buffer += chunk
        message, _, self._buffer = self._buffer.partition(b"\0")
        return json.loads(message)

    def call(self, method: str, timeout: float = 60, **params: Any) -> dict[str, Any]:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if self.session and not method.startswith("Target."):
            message["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)

    def wait_for(self, method: str, timeout: float = 60) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        for event in self.events:
            if event.get("method") == method:
                return event
        while True:
            event = self._read(deadline)
            self.events.append(event)
            if event.get("method") == method:
                return event

    def open(self, url: str) -> None:
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable")
        self.call("Page.navigate", url=url)
        self.wait_for("Page.loadEventFired")

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True,
                           awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def errors(self) -> list[dict[str, Any]]:
        """Uncaught exceptions, console errors and browser log errors (failed loads included)."""
        return [e for e in self.events
                if e.get("method") == "Runtime.exceptionThrown"
                or (e.get("method") == "Runtime.consoleAPICalled"
                    and e["params"]["type"] in ("error", "assert"))
                or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")]

    def close(self) -> None:
        os.kill(self._pid, signal.SIGKILL)
        os.waitpid(self._pid, 0)
        os.close(self._to_browser)
        os.close(self._from_browser)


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
    sizes = browser.evaluate("""Promise.all(Array.from(document.images).map(
        img => img.decode().then(() => [img.naturalWidth, img.naturalHeight])))""")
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
