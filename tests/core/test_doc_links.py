"""Every relative link and image in README.md and docs/**/*.md resolves.

Checked: inline links and images ``[text](target)`` / ``![alt](target)``, reference
definitions ``[label]: target``, and ``<a href>`` / ``<img src>`` in HTML.  A target is a
path relative to the file (it must exist), optionally with ``#anchor`` (it must be a
heading of the target file, slugged as GitHub does), or ``#anchor`` alone (a heading of
the same file).  External links (``http:``, ``https:``, ``mailto:``) are not fetched.
Links inside fenced code blocks and inline code are not links.
"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[2]

_FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
_INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")
# [text](target "title") and ![alt](target); text may hold one level of brackets
_INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*(<[^>]*>|[^)\s]+)(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
_REF_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
_HTML_REF = re.compile(r"<(?:a|img)\b[^>]*?\b(?:href|src)\s*=\s*[\"']([^\"']+)[\"']", re.I)
_HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
_HTML_ANCHOR = re.compile(r"<a\b[^>]*?\b(?:name|id)\s*=\s*[\"']([^\"']+)[\"']", re.I)
_EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)


def doc_files() -> list[Path]:
    """README.md and every markdown file under docs/, sorted."""
    files = [ROOT / "README.md"]
    files += sorted((ROOT / "docs").rglob("*.md"))
    return [f for f in files if f.is_file()]


def _prose_lines(text: str, blank_code: bool = True) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks, inline code blanked if asked."""
    out: list[tuple[int, str]] = []
    fence: str | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        m = _FENCE.match(line)
        if m:
            mark = m.group(1)
            if fence is None:
                fence = mark[0] * 3
            elif mark.startswith(fence):
                fence = None
            continue
        if fence is None:
            if blank_code:
                line = _INLINE_CODE.sub(lambda c: " " * len(c.group(0)), line)
            out.append((number, line))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup out, lower case, punctuation out, spaces to -."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # links and images: their text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML
    text = text.replace("`", "").replace("*", "")
    text = re.sub(r"(?<!\w)_+|_+(?!\w)", "", text)  # emphasis underscores, not snake_case
    text = unicodedata.normalize("NFC", text).strip().lower()
    text = "".join(ch for ch in text if ch.isalnum() or ch in " -_")
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every anchor GitHub gives the headings of a markdown file (duplicates get -1, -2, ...)."""
    seen: dict[str, int] = {}
    found: set[str] = set()
    for _, line in _prose_lines(path.read_text(encoding="utf-8"), blank_code=False):
        for name in _HTML_ANCHOR.findall(line):
            found.add(name)
        m = _HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        found.add(base if n == 0 else f"{base}-{n}")
    return found


def links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every link and image in a markdown file."""
    out: list[tuple[int, str]] = []
    for number, line in _prose_lines(path.read_text(encoding="utf-8")):
        targets = [m.group(1) for m in _INLINE_LINK.finditer(line)]
        m = _REF_DEF.match(line)
        if m:
            targets.append(m.group(1))
        targets += _HTML_REF.findall(line)
        for target in targets:
            if target.startswith("<") and target.endswith(">"):
                target = target[1:-1]
            out.append((number, target))
    return out


def broken_links(docs: list[Path] | None = None, root: Path = ROOT) -> list[str]:
    """One line per link that does not resolve: file:line: target (why)."""
    cache: dict[Path, set[str]] = {}
    broken: list[str] = []
    for doc in doc_files() if docs is None else docs:
        where = doc.relative_to(root)
        for number, target in links(doc):
            if _EXTERNAL.match(target) or target.startswith("//"):
                continue
            path_part, _, anchor = target.partition("#")
            path_part = unquote(path_part.split("?", 1)[0])
            if path_part:
                dest = (doc.parent / path_part).resolve()
                if path_part.startswith("/"):
                    dest = (root / path_part.lstrip("/")).resolve()
                if not dest.exists():
                    broken.append(f"{where}:{number}: {target} (no such file)")
                    continue
            else:
                dest = doc
            if anchor:
                if dest.is_dir() or dest.suffix.lower() != ".md":
                    broken.append(f"{where}:{number}: {target} (anchor into a non-markdown file)")
                    continue
                if dest not in cache:
                    cache[dest] = anchors(dest)
                if unquote(anchor) not in cache[dest]:
                    broken.append(f"{where}:{number}: {target} (no heading #{anchor})")
    return broken


def test_slug_is_githubs():
    assert slug("Quick start") == "quick-start"
    assert slug("`spiralpos locate`: one frame to the camera's pose") == (
        "spiralpos-locate-one-frame-to-the-cameras-pose"
    )
    assert slug("5. Integrity (`integrity.py`)") == "5-integrity-integritypy"
    assert slug("camera.json: the fields") == "camerajson-the-fields"
    assert slug("A / B, and C") == "a--b-and-c"
    assert slug("rolling_shutter in camera.json") == "rolling_shutter-in-camerajson"


def test_link_parser_finds_links_and_skips_code(tmp_path):
    doc = tmp_path / "a.md"
    doc.write_text(
        "# Title\n"
        "## 2. The `lattice/` package\n"
        '[one](b.md) and ![img](img/x.png "t") and `[not](code.md)`\n'
        "```\n[no](fenced.md)\n```\n"
        "[ref]: c.md#part\n"
        '<img src="d.png"> [self](#title)\n',
        encoding="utf-8",
    )
    assert sorted(t for _, t in links(doc)) == sorted(["b.md", "img/x.png", "c.md#part", "d.png", "#title"])
    assert anchors(doc) == {"title", "2-the-lattice-package"}


def test_broken_links_are_reported(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "b.md").write_text("# B part\n", encoding="utf-8")
    doc = tmp_path / "README.md"
    doc.write_text(
        "# Top\n[ok](docs/b.md#b-part) [ok](#top) [x](https://example.org/none)\n"
        "[gone](docs/c.md) [bad anchor](docs/b.md#c-part) [self](#nowhere)\n",
        encoding="utf-8",
    )
    assert broken_links([doc], tmp_path) == [
        "README.md:3: docs/c.md (no such file)",
        "README.md:3: docs/b.md#c-part (no heading #c-part)",
        "README.md:3: #nowhere (no heading #nowhere)",
    ]


def test_every_doc_link_resolves():
    broken = broken_links()
    assert not broken, "broken links in the docs:\n" + "\n".join(broken)


def test_no_doc_links_to_design_notes():
    # the design notes are not in the project: what a reader needs is in the docs
    offenders = [
        f"{doc.relative_to(ROOT)}:{n}: {t}" for doc in doc_files() for n, t in links(doc) if "design-notes" in t
    ]
    assert not offenders, "links to design-notes.md:\n" + "\n".join(offenders)
