"""The documentation site (``mkdocs.yml``, ``docs/``), checked so that it cannot rot.

- ``mkdocs build --strict`` passes: broken links, unresolved cross-references, failed includes
  and the generated tables' own checks (``docs/_hooks/generated.py``) fail it;
- every ``python`` block on the site runs (a page's blocks in order, in one namespace), every
  ``tocc`` command of a ``bash`` block parses with the real command line, and the docstrings'
  ``>>>`` examples pass as doctests;
- every image the built site shows is an output of ``tocc docs-figures``, and its quick figures
  are made (from episodes of half a second) and decode;
- every built page loads in headless Chromium (``tests/_browser.py``) without a console error or
  a request off the site, and every image on it decodes;
- the README is a landing page of at most ~100 lines that links every page of the site.

The build and browser tests need the ``docs`` extra (and Debian's ``chromium``); without them
they are skipped, saying what to install.
"""

from __future__ import annotations

import argparse
import ast
import doctest
import functools
import importlib
import importlib.util
import inspect
import os
import re
import shlex
import subprocess
import sys
import threading
import time
from html.parser import HTMLParser
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urljoin, urlparse

import pytest
from _browser import CHROMIUM, IMAGE_SIZES, DevTools, needs_chromium

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
HAS_MKDOCS = importlib.util.find_spec("mkdocs") is not None
needs_mkdocs = pytest.mark.skipif(not HAS_MKDOCS, reason="no mkdocs: install the docs extra, "
                                  "`pip install -e \".[docs]\"`, to build and check the site")

SNIPPET = re.compile(r'^--8<-- "([^"]+)"$', re.MULTILINE)
FENCE = re.compile(r"^(`{3,})([\w-]*)[^\n]*\n(.*?)^\1\s*$", re.MULTILINE | re.DOTALL)
LANGUAGES = {"python", "pycon", "bash", "text", "json", "toml", "yaml"}
# Blocks that cannot run where the tests run: page → {block index: why}. Their calls are still
# checked against the real signatures (check_calls).
NOT_RUN = {
    "agents/rllib.md": {0: "trains 20 RLlib iterations: needs Ray (the .venv-marl venv) and "
                           "minutes; tests/test_rllib.py runs train() with tiny settings"},
}


# ---- the pages' code blocks ---------------------------------------------------------------------
def page_text(page: Path) -> str:
    """A page's Markdown with its ``--8<--`` includes expanded, as the site shows it."""
    return SNIPPET.sub(lambda m: (ROOT / m.group(1)).read_text(encoding="utf-8"),
                       page.read_text(encoding="utf-8"))


def pages() -> list[Path]:
    """The site's own pages (the figures' tables are written by scripts and hold no code)."""
    return sorted(p for p in DOCS.rglob("*.md") if "figures" not in p.relative_to(DOCS).parts)


def blocks(page: Path, language: str) -> list[str]:
    return [m.group(3) for m in FENCE.finditer(page_text(page)) if m.group(2) == language]


def _name(page: Path) -> str:
    return page.relative_to(DOCS).as_posix()


PYTHON_PAGES = [p for p in pages() if blocks(p, "python")]


def test_every_fence_names_a_known_language():
    for page in pages():
        for m in FENCE.finditer(page_text(page)):
            assert m.group(2) in LANGUAGES, f"{_name(page)}: a ```{m.group(2)} block"
    assert len(PYTHON_PAGES) >= 7   # the pages that teach the API all show it


@pytest.mark.parametrize("page", PYTHON_PAGES, ids=_name)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    """Each page's blocks, in order, in one namespace, in an empty working directory."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": "__docs__"}
    skipped = NOT_RUN.get(_name(page), {})
    for i, code in enumerate(blocks(page, "python")):
        if i in skipped:
            check_calls(code)
            continue
        try:
            exec(compile(code, f"{_name(page)}, python block {i}", "exec"), namespace)  # noqa: S102
        except Exception as exc:
            raise AssertionError(f"{_name(page)}: python block {i} failed:\n{code}") from exc


def check_calls(code: str) -> None:
    """Every call, in ``code``, of a name it imports binds to that function's real signature."""
    tree = ast.parse(code)
    imported = {alias.asname or alias.name: (node.module, alias.name)
                for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                for alias in node.names}
    assert imported, "a block that is not run must at least import what it calls"
    calls = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id in imported:
            module, name = imported[node.func.id]
            function = getattr(importlib.import_module(module), name)
            args = [None] * len(node.args)
            kwargs = {k.arg: None for k in node.keywords if k.arg}
            inspect.signature(function).bind(*args, **kwargs)
            calls += 1
    assert calls, "no call of an imported function to check"


def test_check_calls_catches_a_call_that_does_not_bind():
    check_calls("from agents.rllib_train import train\ntrain(2, {}, address=None)")
    with pytest.raises(TypeError):   # env_config missing
        check_calls("from agents.rllib_train import train\ntrain(2, address=None)")
    with pytest.raises(TypeError):
        check_calls("from agents.policies import load_policy\nload_policy('x', trust=True)")


def test_docstring_examples_pass():
    """The ``>>>`` examples in the packages' docstrings, as doctests."""
    tried = 0
    for package in ("tocc_env", "baselines", "agents"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if ">>>" not in path.read_text(encoding="utf-8"):
                continue
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            result = doctest.testmod(importlib.import_module(name), report=True)
            assert result.failed == 0, f"{name}: {result.failed} doctest(s) failed"
            tried += result.attempted
    assert tried > 0


# ---- the shell blocks' commands ----------------------------------------------------------------
def _tocc_parse(words: list[str]) -> argparse.Namespace:
    """``tocc WORDS`` parsed as ``agents.cli`` parses it (the chosen subcommand's arguments
    added), without running it."""
    from agents.cli import COMMANDS

    parser = argparse.ArgumentParser(prog="tocc", exit_on_error=False)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, _) in COMMANDS.items():
        p = sub.add_parser(name, exit_on_error=False)
        if name == words[0]:
            importlib.import_module(module).add_arguments(p)
    return parser.parse_args(words)


def shell_commands(code: str) -> list[list[str]]:
    """The commands of a shell block: continuations joined, comments dropped, ``&&`` split,
    ``$(seq a b)`` expanded and ``<placeholders>`` filled in."""
    code = re.sub(r"\\\n\s*", " ", code)
    code = re.sub(r"\$\(seq (\d+) (\d+)\)",
                  lambda m: " ".join(map(str, range(int(m.group(1)), int(m.group(2)) + 1))), code)
    code = re.sub(r"<[\w-]+>", "x", code)
    out = []
    for line in code.splitlines():
        for part in re.split(r"&&|;", line.split(" #")[0] if not line.startswith("#") else ""):
            words = shlex.split(part)
            if words:
                out.append(words)
    return out


def test_shell_blocks_name_real_commands_options_files_and_extras():
    tomllib = pytest.importorskip("tomllib")   # Python 3.11+
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
                 ["optional-dependencies"])
    seen = 0
    for page in pages():
        for code in blocks(page, "bash"):
            for words in shell_commands(code):
                where = f"{_name(page)}: {' '.join(words)}"
                if words[0] == "tocc":
                    try:
                        _tocc_parse(words[1:])
                    except (argparse.ArgumentError, SystemExit) as exc:
                        raise AssertionError(f"{where}: {exc}") from exc
                    seen += 1
                elif words[:2] == ["pip", "install"]:
                    for spec in words[2:]:
                        m = re.fullmatch(r"\.\[([\w,-]+)\]", spec)
                        if m:
                            assert set(m.group(1).split(",")) <= extras, where
                elif words[0] in ("python", "python3"):
                    rest = words[1:]
                    if rest[:1] == ["-m"]:
                        module = rest[1]
                        assert importlib.util.find_spec(module) is not None, where
                        rest = rest[2:] if module == "pytest" else []
                    for word in rest:
                        if word.endswith(".py") and not word.startswith("-"):
                            assert (ROOT / word).is_file(), where
    assert seen >= 5


def test_shell_command_parsing_can_fail():
    with pytest.raises((argparse.ArgumentError, SystemExit)):
        _tocc_parse(["benchmark", "--polices", "greedy"])
    assert shell_commands("a --x \\\n  --y $(seq 1 3) <run> && b  # c") == [
        ["a", "--x", "--y", "1", "2", "3", "x"], ["b"]]


# ---- the figures ------------------------------------------------------------------------------
def test_quick_figures_are_made_and_decode(tmp_path):
    from PIL import Image

    from agents import docs_figures

    assert docs_figures.main(["--smoke", "--out", str(tmp_path)]) == 0
    quick = [path for f in docs_figures.FIGURES if f.quick for path in f.outputs]
    assert quick
    for path in quick:
        with Image.open(tmp_path / path) as image:
            image.load()
            assert image.width > 100 and image.height > 100, path


def test_unknown_figure_is_refused():
    from agents import docs_figures

    assert docs_figures.main(["nosuch"]) == 2


# ---- the built site -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    if not HAS_MKDOCS:
        pytest.skip("no mkdocs: install the docs extra, `pip install -e \".[docs]\"`")
    out = tmp_path_factory.mktemp("site")
    start = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                          str(out)], check=False, cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert run.returncode == 0, f"mkdocs build --strict failed:\n{run.stdout}\n{run.stderr}"
    print(f"mkdocs build --strict: {time.monotonic() - start:.1f} s")
    return out


def _nav_pages() -> list[str]:
    import yaml

    def walk(node) -> list[str]:
        if isinstance(node, str):
            return [node]
        if isinstance(node, list):
            return [p for item in node for p in walk(item)]
        return [p for value in node.values() for p in walk(value)]

    return walk(yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))["nav"])


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.sources: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "img":
            self.sources.append(dict(attrs)["src"] or "")


def _html_pages(site: Path) -> list[Path]:
    return sorted(p for p in site.rglob("*.html") if p.name != "404.html")


@needs_mkdocs
def test_site_builds_strict_with_every_page(site):
    for page in _nav_pages():
        built = site / (page[:-3] + "/index.html" if page != "index.md" else "index.html")
        assert built.is_file(), page
    environment = (site / "environment" / "index.html").read_text(encoding="utf-8")
    assert "generated:" not in environment   # every marker was replaced
    from tocc_env.observation import ObservationLayout
    for name in ObservationLayout().slices:
        assert f"<code>{name}</code>" in environment, name


@needs_mkdocs
def test_every_image_on_the_site_is_made_by_docs_figures(site):
    from agents.docs_figures import outputs

    made = {f"figures/{path}" for path in outputs()}
    shown = set()
    for page in _html_pages(site):
        parser = _Images()
        parser.feed(page.read_text(encoding="utf-8"))
        base = "/" + page.relative_to(site).as_posix()
        for src in parser.sources:
            path = urlparse(urljoin(base, src)).path.lstrip("/")
            assert path in made, f"{page.relative_to(site)} shows {path}, which " \
                "tocc docs-figures does not make"
            assert (site / path).is_file(), path
            shown.add(path)
    assert len(shown) >= 10


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        pass


@pytest.fixture(scope="module")
def served(site):
    """The site over HTTP on localhost: its search runs in a web worker and fetches its index,
    which Chromium blocks for file:// pages, so a file:// check would report errors that no
    served copy has."""
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(site)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


@needs_mkdocs
@needs_chromium
def test_every_page_loads_in_chromium_without_errors(site, served, tmp_path):
    devtools = DevTools(CHROMIUM, tmp_path / "chromium-profile")
    try:
        devtools.open("about:blank")
        for page in _html_pages(site):
            url = urljoin(served, page.relative_to(site).as_posix())
            devtools.goto(url)
            sizes = devtools.evaluate(IMAGE_SIZES)
            assert all(w > 0 and h > 0 for w, h in sizes), (url, sizes)
            devtools.evaluate("new Promise(done => setTimeout(done, 200))")   # late errors
            assert devtools.errors() == [], url
            requests = [e["params"]["request"]["url"] for e in devtools.events
                        if e.get("method") == "Network.requestWillBeSent"]
            off_site = [u for u in requests if not u.startswith((served, "data:", "blob:"))]
            assert not off_site, (url, off_site)
    finally:
        devtools.close()


# ---- the README ---------------------------------------------------------------------------------
def test_readme_is_a_landing_page_linking_every_page_of_the_site():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 100
    linked = set(re.findall(r"\]\((docs/[^)#]+\.md)", readme))
    for path in linked:
        assert (ROOT / path).is_file(), path
    if HAS_MKDOCS:
        missing = {f"docs/{p}" for p in _nav_pages()} - linked
        assert not missing, f"the README does not link {sorted(missing)}"
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", readme):
        assert (ROOT / image).is_file(), image
