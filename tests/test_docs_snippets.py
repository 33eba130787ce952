"""Every ```python snippet of README.md and docs/*.md runs as written: in order within a file, one
namespace per file (a later snippet may use an earlier one's names), from the repository root."""

import re
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", flags=re.S | re.M)


def snippets(path: Path) -> list[tuple[int, str]]:
    """(line number of the fence, code) of each ```python block of ``path``."""
    text = path.read_text()
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in FENCE.finditer(text)]


def test_the_snippets_are_found():
    found = {path.name: len(snippets(path)) for path in FILES}
    assert found["README.md"] >= 1 and found["library.md"] >= 4, found


@pytest.mark.parametrize("path", [p for p in FILES if snippets(p)], ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_snippet_runs_as_written(path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    namespace: dict = {"__name__": "__docs__"}
    for line, code in snippets(path):
        label = f"{path.relative_to(ROOT)}:{line}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a snippet may show an ambiguous or unclean result; it must still run
            try:
                exec(compile(code, label, "exec"), namespace)
            except Exception as exc:  # noqa: BLE001 - name the snippet that failed, with its error
                pytest.fail(f"the snippet at {label} fails: {type(exc).__name__}: {exc}")
