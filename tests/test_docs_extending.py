"""Every ```python block of docs/extending.md runs on its own and its asserts hold.

Each block runs in a fresh namespace (as a reader would paste it into a new session). The
blocks register names in navenv's and agents' process-wide tables (scenarios, uncertainties,
policy loaders); they use names no other test uses (``doc_example_*``), and the fixture below
puts the tables back as they were afterwards, so other tests in the same process never see
them.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest

PAGE = Path(__file__).resolve().parent.parent / "docs" / "extending.md"
_HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t#]*$")


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "top"


def python_blocks(text: str) -> list[tuple[str, str, int]]:
    """``(id, source, first line)`` of every ```python block, the id from the nearest heading
    above it outside code fences (numbered when a heading holds several blocks)."""
    found = []
    heading, fence, body, first = "top", None, [], 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        if fence is None:
            if line.startswith("```"):
                fence, body, first = line[3:].strip(), [], lineno + 1
            elif m := _HEADING.match(line):
                heading = _slug(m.group(1))
        elif line.strip() == "```":
            if fence == "python":
                found.append((heading, "\n".join(body) + "\n", first))
            fence = None
        else:
            body.append(line)
    assert fence is None, f"{PAGE}: a code fence is not closed"
    counts: dict[str, int] = {}
    for slug, _, _ in found:
        counts[slug] = counts.get(slug, 0) + 1
    seen: dict[str, int] = {}
    out = []
    for slug, src, line in found:
        seen[slug] = seen.get(slug, 0) + 1
        out.append((f"{slug}-{seen[slug]}" if counts[slug] > 1 else slug, src, line))
    return out


BLOCKS = python_blocks(PAGE.read_text(encoding="utf-8"))


def _registries() -> list[dict]:
    """The process-wide name tables the page's examples add to."""
    from agents import spec
    from navenv import scenarios, uncertainty

    tables = [spec.POLICY_LOADERS, getattr(scenarios, "_SCENARIOS", None),
              getattr(uncertainty, "_REGISTRY", None)]
    return [t for t in tables if isinstance(t, dict)]


@pytest.fixture
def restore_registries():
    tables = _registries()
    saved = [dict(t) for t in tables]
    yield
    for table, before in zip(tables, saved, strict=True):
        table.clear()
        table.update(before)


def test_page_has_an_example_per_extension_point():
    assert len(BLOCKS) >= 5
    ids = {b[0] for b in BLOCKS}
    for topic in ("scenario", "trigger", "uncertaint", "reward", "loader"):
        assert any(topic in i for i in ids), (topic, sorted(ids))


@pytest.mark.parametrize(("source", "line"), [pytest.param(s, n, id=i) for i, s, n in BLOCKS])
def test_block_runs(source, line, restore_registries):
    code = compile("\n" * (line - 1) + source, str(PAGE), "exec")
    with warnings.catch_warnings():
        # A warning from navenv (a clipped threshold, an ignored option) means the example
        # does not do what its text says.
        warnings.simplefilter("error", UserWarning)
        # pettingzoo.test's import of PettingZoo's own deprecated modules, not navenv's.
        warnings.filterwarnings("ignore", category=DeprecationWarning, module="pettingzoo")
        exec(code, {"__name__": "docs_extending_example"})
