"""Rewrite each dvc.yaml stage's ``src/`` deps as the import closure of the stage's entry point.

    python benchmarks/dvc_code_deps.py

``tests/test_layout.py`` checks that dvc.yaml lists exactly these; run this after moving
code between modules, then ``dvc status`` shows which stages the move made stale.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from test_layout import code_deps  # noqa: E402

STAGE = re.compile(r"^  ([a-z-]+):\s*$")
SOURCE_DEP = re.compile(r"^      - src/")


def rewrite(text: str) -> str:
    """dvc.yaml with each stage's run of ``src/`` deps replaced by ``code_deps(stage)``."""
    lines, out, stage, i = text.splitlines(keepends=True), [], None, 0
    while i < len(lines):
        if match := STAGE.match(lines[i]):
            stage = match.group(1)
        if stage and SOURCE_DEP.match(lines[i]):
            while i < len(lines) and SOURCE_DEP.match(lines[i]):
                i += 1
            out += [f"      - {dep}\n" for dep in code_deps(stage)]
            continue
        out.append(lines[i])
        i += 1
    return "".join(out)


if __name__ == "__main__":
    path = REPO / "dvc.yaml"
    path.write_text(rewrite(path.read_text()))
    print(f"rewrote the src/ deps of {path}")
