"""Every scripts/fig_*.py runs in quick mode and writes what it says."""

from pathlib import Path

import pytest

from tests.scripts_loader import load_script

SCRIPTS = sorted((Path(__file__).resolve().parent.parent / "scripts").glob("fig_*.py"))


def test_the_three_figure_scripts_exist():
    assert {p.stem for p in SCRIPTS} >= {"fig_sdp_vs_refinement", "fig_direction_error", "fig_real_flight"}


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_script_runs_quick_and_writes_pngs(path, tmp_path):
    written = load_script(path).run(tmp_path / "figures", quick=True)
    pngs = [p for p in written if p.suffix == ".png"]
    assert pngs
    for p in written:
        assert p.exists() and p.stat().st_size > 0
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_direction_error_script_resumes_its_sweep(tmp_path):
    module = load_script(next(p for p in SCRIPTS if p.stem == "fig_direction_error"))
    module.run(tmp_path, quick=True)
    results = tmp_path / "fig_direction_error_quick.jsonl"
    before = results.read_text()
    module.run(tmp_path, quick=True)  # everything is there already: nothing is recomputed
    assert results.read_text() == before
