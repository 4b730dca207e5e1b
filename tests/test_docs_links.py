"""Every repository path the README and docs/ name exists (a renamed module or a missing page
is caught here, not by a reader)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PATH = re.compile(r"(?<![\w./-])((?:docs|benchmarks|deploy|fuzz|daemon|adapters|tests|docker|\.ci)/[\w./-]*[\w/])")


def named_paths() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = page.read_text()
        for m in PATH.finditer(text):
            if text[m.end() : m.end() + 1] in ("*", "{"):
                continue  # a glob or brace pattern, not one path
            out.setdefault(m.group(1).split("::")[0], set()).add(page.name)
    return out


def test_named_paths_exist():
    paths = named_paths()
    assert len(paths) > 30  # the scan finds the references (it is not vacuous)
    missing = {p: sorted(pages) for p, pages in paths.items() if not (ROOT / p).exists()}
    assert not missing, missing
