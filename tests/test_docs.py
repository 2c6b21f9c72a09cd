"""The README and docs/: generated blocks fresh, relative links resolving, no history.

A generated block (``<!-- generated:NAME -->``) is rendered again in memory and compared with
the file: a stale one fails here, and ``make docs`` rewrites it. Links are checked as GitHub
resolves them: a relative file, and a ``#anchor`` against the slugs of that file's headings.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from leadthrough import docs

ROOT = Path(__file__).resolve().parents[1]
DOCS = docs.documents(ROOT)
README_MAX_LINES = 200
#: What a user's guide does not say: dates, run stories, issue numbers as headings or asides.
HISTORY = re.compile(r"2026-|\btoday\b|this session|\(issue \d+\)|\bissue \d+\b", re.I)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1\s*$", re.S | re.M)
CODE_SPAN = re.compile(r"`[^`\n]*`")
BENCH_BLOCK = re.compile(r"<!-- bench:([\w.-]+) -->.*?<!-- /bench:\1 -->", re.S)


def _prose(text: str) -> str:
    """``text`` without fenced code blocks and code spans (their brackets are no links)."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).replace("`", "").strip().lower()
    return "".join(c for c in text if c.isalnum() or c in " -_").replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every heading anchor of a Markdown text (a repeated heading gets ``-1``, ``-2``, ...)."""
    out: set[str] = set()
    for line in FENCE.sub("", text).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base, n = slug(m.group(1)), 0
        name = base
        while name in out:
            n += 1
            name = f"{base}-{n}"
        out.add(name)
    return out


def broken_links(doc: Path, text: str) -> list[str]:
    """The relative links of ``text`` (the document ``doc``) that resolve to no file or anchor."""
    bad = []
    for target in LINK.findall(_prose(text)):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            bad.append(f"{doc.name}: ({target}): no file {dest}")
        elif anchor and dest.suffix == ".md":
            dest_text = text if dest == doc else dest.read_text(encoding="utf-8")
            if anchor not in anchors(dest_text):
                bad.append(f"{doc.name}: ({target}): no heading #{anchor} in {dest.name}")
    return bad


def history(text: str) -> list[str]:
    """Lines outside the benchmarks' blocks that recount history (dates, today, issue numbers)."""
    body = BENCH_BLOCK.sub("", text)
    return [line.strip() for line in body.splitlines() if HISTORY.search(line)]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_generated_blocks_are_fresh(doc: Path) -> None:
    text = doc.read_text(encoding="utf-8")
    assert docs.render(text, doc) == text, f"{doc.name}: a generated block is stale: run `make docs`"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_relative_links_resolve(doc: Path) -> None:
    assert broken_links(doc, doc.read_text(encoding="utf-8")) == []


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_history(doc: Path) -> None:
    assert history(doc.read_text(encoding="utf-8")) == [], f"{doc.name}: state what is; history belongs in git"


def test_readme_is_short() -> None:
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail to docs/"


def test_readme_types_no_demo_figures() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "<!-- generated:demo-headline -->" in text, "the README's demo table is generated (make docs)"


def test_every_generator_is_used() -> None:
    used = {m.group("name") for doc in DOCS for m in docs.BLOCK.finditer(doc.read_text(encoding="utf-8"))}
    assert set(docs.generators()) <= used, f"generators no document uses: {set(docs.generators()) - used}"


# ------------------------------------------------------------------ the checks catch what they should


def test_a_mutated_block_is_stale() -> None:
    doc = ROOT / "docs" / "operations.md"
    text = doc.read_text(encoding="utf-8")
    mutated = text.replace("| `lockstep_wait` | float > 0 | 4 |", "| `lockstep_wait` | float > 0 | 5 |")
    assert mutated != text, "the deploy reference lists timeouts.lockstep_wait with its default"
    assert docs.render(mutated, doc) == text


def test_the_readme_study_table_is_the_committed_summary(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Each cell of the README's study table comes from docs/data/study-summary.json: one changed
    figure in the summary makes the README stale."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    summary = docs._load(docs.STUDY_SUMMARY)
    pred = summary["strategies"]["predictive"]["by_behaviour"]["reactive"]
    cell = f"{pred['crossings']} of {pred['runs']} ("
    assert f"| `predictive` | {cell}" in readme, "the README's study table shows predictive's reactive crossings"
    pred["crossings"] += 1
    changed = tmp_path / "study-summary.json"
    changed.write_text(json.dumps(summary), encoding="utf-8")
    monkeypatch.setattr(docs, "STUDY_SUMMARY", changed)
    assert docs.render(readme, ROOT / "README.md") != readme


def test_a_block_without_generator_is_refused() -> None:
    with pytest.raises(KeyError, match="no generator"):
        docs.render("<!-- generated:nonesuch -->\nx\n<!-- /generated:nonesuch -->\n")


def test_a_broken_link_is_found() -> None:
    doc = ROOT / "README.md"
    text = "[a](docs/nonesuch.md) [b](docs/results.md#nonesuch) [c](#quick-start) `[d](x.md)` [e](https://x.org)"
    bad = broken_links(doc, text + "\n## Quick start\n")
    assert len(bad) == 2, bad


def test_history_is_found() -> None:
    assert len(history("## Security (issue 13)\nmeasured 2026-12-20\nas seen today\nfine\n")) == 3
    assert history("<!-- bench:x -->\n_Measured 2026-12-20._\n<!-- /bench:x -->\n") == []


def test_slugs_are_githubs() -> None:
    assert slug("Beyond the paper: thousands of operators") == "beyond-the-paper-thousands-of-operators"
    assert slug("Heartbeat, holds and the enabling switch") == "heartbeat-holds-and-the-enabling-switch"
    assert slug("`servo:` placement") == "servo-placement"
