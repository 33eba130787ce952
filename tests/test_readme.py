"""The README keeps its promises: its Python snippet runs, and its first two commands are the
install + main job and the install + test command that .ci/run runs."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_library_snippet_runs_and_says_what_it_claims(monkeypatch, capsys):
    monkeypatch.chdir(README.parent)
    text = README.read_text()
    (snippet,) = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    exec(compile(snippet, "README.md", "exec"), {})
    out = capsys.readouterr().out.split()
    assert out[0] == "True" and 0.9 < float(out[1]) < 1.4


def test_the_first_two_commands_install_and_run():
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
    main_job, tests = blocks[0].strip(), blocks[1].strip()
    assert "pip install" in main_job and "fglocal solve scenarios/dstg_flight.csv" in main_job
    assert "pip install" in tests and "pytest" in tests and "ruff check" in tests and "mypy" in tests
    assert len(README.read_text().splitlines()) <= 250
