"""The pages under docs/ as the code and the other pages cite them.

- Every cited page exists, and every cited anchor (``docs/<page>.md#<anchor>`` anywhere in the
  sources, or a relative markdown link ``[text](<page>.md#<anchor>)`` in a page) is a heading
  of that page (its GitHub slug) or an explicit ``<a id="...">``.
- No source or page cites the research notes that lived outside the repository: what the
  code relies on is written down in docs/operators.md.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Where citations of the docs are looked for.
CITING = ("setreps", "backends", "tests", "docs", "README.md")
#: Where citations of the external notes are not allowed.
SELF_CONTAINED = ("setreps", "backends", "tests", "docs", "README.md")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".rst", ".txt"}

#: A page cited by its path from the repository root, with an optional anchor.
ROOT_REFERENCE = re.compile(r"(?<![\w./-])(docs/[\w./-]*?\.md)(?:#([\w-]+))?")
#: A markdown link target (no URL scheme), relative to the page it is in.
MARKDOWN_LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
#: Citations of the research notes, the peer survey and the design note (outside the repository).
EXTERNAL = re.compile(r"notes\s*§|notes section|notes/|algorithms\.md|DESIGN\.md|peers\s*§|peers section|peers\.md")

FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$")
EXPLICIT_ANCHOR = re.compile(r"<a\s+(?:[^>]*\s)?(?:id|name)\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)


def sources(tops: tuple[str, ...]) -> list[Path]:
    """The text files under ``tops`` (directories or files, relative to the root), this file
    excepted (its patterns would cite themselves)."""
    out = []
    for top in tops:
        path = ROOT / top
        files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        out += [p for p in files if p.suffix in TEXT_SUFFIXES and p.resolve() != Path(__file__).resolve()
                and "__pycache__" not in p.parts]
    return out


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: the rendered text (links and code marks removed),
    lowercase, punctuation other than hyphens and underscores dropped, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # [text](url) -> text
    text = re.sub(r"<[^>]+>", "", text).replace("`", "").replace("*", "")
    text = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return text.replace(" ", "-")


@lru_cache(maxsize=None)
def anchors(page: Path) -> frozenset[str]:
    """The anchors of a markdown page: heading slugs (repeated ones numbered as GitHub does)
    and explicit <a id=...>, outside fenced code blocks."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        found.update(EXPLICIT_ANCHOR.findall(line))
        m = HEADING.match(line)
        if m:
            base = slug(m.group(1))
            count = seen.get(base, 0)
            seen[base] = count + 1
            found.add(base if count == 0 else f"{base}-{count}")
    return frozenset(found)


def citations() -> list[tuple[Path, int, Path, str | None]]:
    """(citing file, line, cited page, anchor or None) for every citation of a docs page."""
    out = []
    for path in sources(CITING):
        text = path.read_text(encoding="utf-8")
        for m in ROOT_REFERENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            out.append((path, line, ROOT / m.group(1), m.group(2)))
        if path.suffix != ".md":
            continue
        for m in MARKDOWN_LINK.finditer(text):
            target = m.group(1)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
                continue  # a URL
            page, _, anchor = target.partition("#")
            if page and not page.endswith(".md"):
                continue  # a figure, a table file, a folder
            line = text.count("\n", 0, m.start()) + 1
            out.append((path, line, (path.parent / page) if page else path, anchor or None))
    return out


def where(path: Path, line: int) -> str:
    return f"{path.relative_to(ROOT)}:{line}"


def test_slug_follows_github():
    assert slug("1. The contract, and why it is what it is") == "1-the-contract-and-why-it-is-what-it-is"
    assert (slug("The outputs of a run: `steps.csv` and `summary.json`")
            == "the-outputs-of-a-run-stepscsv-and-summaryjson")
    assert slug("H-polytopes: where the exact pipeline stops") == "h-polytopes-where-the-exact-pipeline-stops"


def test_the_operators_page_has_the_cited_sections():
    """The sections the code points to (docs/operators.md), whether or not a citation exists yet."""
    required = {"cz-representation", "cz-difference", "cz-inscribed-radius", "cz-reduction", "ellipsoid",
                "ellipsoid-sum", "ellipsoid-difference", "ellipsoid-box-intersection", "ellipsoid-controller",
                "hpolytope", "hpolytope-cap", "hessian-bounds", "planners", "zonotope"}
    assert required <= anchors(ROOT / "docs" / "operators.md")


def test_cited_pages_and_anchors_exist():
    refs = citations()
    assert any(page.name == "operators.md" and anchor for _, _, page, anchor in refs)
    missing = []
    for path, line, page, anchor in refs:
        if not page.is_file():
            missing.append(f"{where(path, line)}: {page.relative_to(ROOT)} does not exist")
        elif anchor is not None and anchor not in anchors(page.resolve()):
            missing.append(f"{where(path, line)}: {page.resolve().relative_to(ROOT)} has no anchor #{anchor}")
    assert not missing, "broken citations of docs pages:\n" + "\n".join(missing)


def test_no_citation_of_notes_outside_the_repository():
    found = []
    for path in sources(SELF_CONTAINED):
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if EXTERNAL.search(line):
                found.append(f"{where(path, number)}: {line.strip()}")
    assert not found, ("cites notes that are not in the repository (point to docs/operators.md "
                       "instead):\n" + "\n".join(found))


def test_the_plugin_guide_states_the_kits_tolerances():
    """docs/plugins.md quotes the kit's tolerance and its outside probe with their values."""
    from setreps import testing

    text = (ROOT / "docs" / "plugins.md").read_text(encoding="utf-8")
    tol = re.search(r"`setreps\.testing\.TOL` = ([0-9.e-]+)", text)
    step = re.search(r"probed ([0-9.e-]+) beyond the boundary\s*\(`OUTSIDE_STEP`\)", text)
    assert tol and float(tol.group(1)) == testing.TOL
    assert step and float(step.group(1)) == testing.OUTSIDE_STEP
