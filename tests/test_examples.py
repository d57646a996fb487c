"""Each runnable example under examples/ runs against the front door and says what it should."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import sldseg.core

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))


def _run(script: Path, *args: str) -> str:
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600,
                          cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def test_there_are_numbered_examples_and_each_uses_only_the_front_door():
    assert len(EXAMPLES) >= 5
    for path in EXAMPLES:
        used = set(re.findall(r"\bs\.(\w+)", path.read_text()))
        assert used <= set(sldseg.core.__all__), (path.name, used - set(sldseg.core.__all__))


def test_the_front_door_lists_names_that_exist():
    assert len(sldseg.core.__all__) == len(set(sldseg.core.__all__))
    missing = [n for n in sldseg.core.__all__ if not hasattr(sldseg.core, n)]
    assert not missing, missing


def test_01_slds_from_a_scan():
    out = _run(EXAMPLES[0])
    n_points, n_slds = (int(x.replace(",", "")) for x in re.findall(r"([\d,]+) (?:points|SLDs)", out)[:2])
    assert n_points == 29_768 and 100 < n_slds < n_points / 8


def test_02_poses_and_why_some_fail():
    out = _run(EXAMPLES[1])
    assert re.search(r"601 SLDs: ok 534", out), out  # the channel scene at its stored base
    failed = [line for line in out.splitlines() if re.match(r"SLD \d+: (joint_limits|environment_collision)", line)]
    assert len(failed) == 3 and all(re.search(r"\d\.\d+ ?(m|°) [<>] ", line) for line in failed), out


def test_03_segments_and_the_plans():
    out = _run(EXAMPLES[2])
    for plan in ("boustrophedon", "segments_boustrophedon", "segments_graph_walk", "segments_optimised",
                 "optimised_no_segments", "segments_passes"):
        assert re.search(rf"^  {plan} +cycle .*\d+ % on target", out, re.M), (plan, out)
    assert re.search(r"^exported: the fastest plan with at least 90% of the maintained area on target", out, re.M), out
    before, after = (int(x) for x in re.search(r"(\d+) -> (\d+) segments", out).groups())
    assert after > before


def test_04_export_to_krl_and_ros(tmp_path):
    out = _run(EXAMPLES[3], str(tmp_path))
    for name in ("plan.json", "waypoints.csv", "sldseg_plan.src", "sldseg_plan.dat", "trajectories.yaml"):
        assert (tmp_path / name).is_file() and str(tmp_path / name) in out, name
    assert "PTP" in (tmp_path / "sldseg_plan.src").read_text()
    assert re.search(r"sldseg_plan\.src, .*sldseg_plan\.dat: clean", out)  # read back and replayed
    assert re.search(r"trajectories\.yaml: clean", out)
    assert re.search(r"runnable: \d+ runs split, [1-9]\d* links planned around the steel, 0 motions with problems", out)


def test_05_a_campaign_along_a_rail(tmp_path):
    out = _run(EXAMPLES[4], str(tmp_path))
    stations = int(re.search(r"(\d+) stations", out).group(1))
    covered, coverable = (int(x) for x in re.search(r"(\d+) of (\d+) coverable", out).groups())
    assert stations >= 2 and covered == coverable > 1000, out
    assert (tmp_path / "campaign.json").is_file()
    assert len(list(tmp_path.glob("station_*/plan.json"))) == stations


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_each_example_has_a_docstring_saying_how_to_run_it(path):
    text = path.read_text()
    assert text.startswith('"""') and f"python examples/{path.name}" in text
