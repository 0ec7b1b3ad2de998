"""The README stays readable: the Quick start has exactly two commands, no paragraph runs
over about 120 words (details belong in docs/)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"
MAX_WORDS = 130  # "about 120"


def _paragraphs(text: str) -> list[str]:
    """Prose paragraphs: blank-line separated blocks outside code fences, tables, headings
    and lists' first lines kept (a list item is its own paragraph)."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    out = []
    for block in re.split(r"\n\s*\n", text):
        # a list item starts a paragraph of its own
        for item in re.split(r"\n(?=\s*(?:\d+\.|[-*]) )", block):
            lines = [ln for ln in item.splitlines() if ln.strip() and not ln.lstrip().startswith(("|", "#", "<!--"))]
            if lines:
                out.append(" ".join(lines))
    return out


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
