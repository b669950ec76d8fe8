"""The documentation's links resolve, and the API site covers every public module.

Oracles: the file system (a relative link names a file or folder that exists) and GitHub's
anchor rule for Markdown headings (``compassgait.reproduce.slug``, itself pinned by
``tests/test_reproduce_record.py``); for the API pages, the package's own module files. The
site itself is built with ``mkdocs build --strict`` by ``.ci/run`` (the ``docs`` extra).
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

from compassgait.reproduce import slug

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# [text](target) outside code; images too. Targets with a scheme or a bare anchor are handled
# separately.
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^()\s]+(?:\([^()]*\))?[^()\s]*)\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def _prose(text: str) -> str:
    """The Markdown without fenced code blocks and inline code spans."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def _anchors(md: Path) -> set[str]:
    """GitHub anchors of every heading of a Markdown file (duplicates get -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", md.read_text()).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        a = slug(m.group(1))
        n = seen.get(a, 0)
        seen[a] = n + 1
        out.add(a if n == 0 else f"{a}-{n}")
    return out


def _links(page: Path) -> list[str]:
    return [m.group(1) for m in LINK.finditer(_prose(page.read_text()))]


def test_pages_have_links():
    # the parser finds the README's links at all (else every test below passes vacuously)
    assert len(_links(ROOT / "README.md")) >= 10


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_relative_link_resolves(page):
    bad = []
    for target in _links(page):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = page if not path else (page.parent / unquote(path)).resolve()
        if not dest.exists():
            bad.append(f"{target}: no such file")
            continue
        if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading with anchor #{anchor} in {dest.name}")
    assert not bad, f"{page.relative_to(ROOT)}:\n" + "\n".join(bad)


def test_anchor_rule_on_a_known_heading():
    # the rule the link check relies on, on a heading with code, punctuation and a dash
    assert slug("Appendix mode (`benchmarks/appendix_throughput.py`)") == \
        "appendix-mode-benchmarksappendix_throughputpy"
    assert "claims-audit-which-factor-moves-each-headline-number-toward-the-thesis" in \
        _anchors(ROOT / "docs" / "fidelity.md")


def _api_targets() -> tuple[set[str], set[str]]:
    """(modules named by a ``::: name`` directive in docs/api/*.md, those rendered with their
    submodules)."""
    named, recursive = set(), set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        blocks = re.split(r"^(?=::: )", page.read_text(), flags=re.M)
        for b in blocks:
            m = re.match(r"::: ([\w.]+)", b)
            if not m:
                continue
            named.add(m.group(1))
            if re.search(r"show_submodules:\s*true", b.split("\n\n")[0]):
                recursive.add(m.group(1))
    return named, recursive


def _public_modules() -> list[str]:
    mods = []
    for f in sorted((ROOT / "compassgait").rglob("*.py")):
        parts = f.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts) or parts[-1] == "__main__":
            continue
        mods.append(".".join(parts))
    return mods


def test_api_pages_cover_every_public_module():
    named, recursive = _api_targets()
    assert "compassgait" in named
    missing = []
    for mod in _public_modules():
        parents = [".".join(mod.split(".")[:i]) for i in range(1, mod.count(".") + 1)]
        if mod not in named and not any(p in recursive for p in parents):
            missing.append(mod)
    assert not missing, ("modules without an API page (add a `::: name` directive to a "
                         f"docs/api/*.md page): {missing}")


def test_api_pages_are_in_the_site_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        assert f"api/{page.name}" in nav, page.name
