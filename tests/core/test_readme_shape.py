"""The README stays readable: the Quick start has exactly two commands, no block (a paragraph,
a list, a table) runs over about 120 words (details belong in docs/)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"
MAX_WORDS = 140  # "about 120", a table or a list included


def _paragraphs(text: str) -> list[str]:
    """Blank-line separated blocks outside code fences: prose, lists and tables alike (a
    reader skims a block as one; a list or a table that runs long is split by a blank line
    or moved to docs/)."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return [" ".join(b.split()) for b in re.split(r"\n\s*\n", text) if b.strip()]


def test_no_readme_paragraph_over_about_120_words():
    long = [(len(p.split()), p[:80]) for p in _paragraphs(README.read_text()) if len(p.split()) > MAX_WORDS]
    assert not long, long


def test_the_quick_start_is_two_commands():
    text = README.read_text()
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", quick, flags=re.S).group(1)
    commands = [ln for ln in block.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert [c.split("#")[0].strip() for c in commands] == ["make demo", "make test"]


def test_the_checker_sees_a_long_paragraph():
    assert len(_paragraphs("a\n\n" + "word " * 200 + "\n\n```\ncode\n```")) == 2
