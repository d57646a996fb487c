"""One start-up for every command (issue 22): the base a command uses, where it came from, and that
it is the one the app uses for the same cloud."""

from __future__ import annotations

import json

import numpy as np

from sldseg.app.cli import build_parser, main
from sldseg.app.options import inputs_from_args
from sldseg.app.session import Request, Session
from sldseg.core.bundled import bundled
from sldseg.core.robot.model import base_pose
from sldseg.core.robot.placement import sidecar_base
from sldseg.core.settings import Settings, write_settings
from tests.conftest import SCANS

CHANNEL = bundled("scenes", "channel.ply")
BEAMS = SCANS / "steel_beams_tls.txt"


def _inputs(*argv: str):
    return inputs_from_args(build_parser().parse_args(list(argv)))


def test_plan_without_base_uses_the_sidecar_and_says_so(tmp_path, capsys):
    assert main(["plan", str(CHANNEL), "--out", str(tmp_path), "--solver-seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "robot base        (-0.450, 0.000, 0.000) m, yaw 0.0 deg, from channel.base.json" in out
    assert "SLDs              601, with a pose 534" in out and "segments          5," in out
    plan = json.loads((tmp_path / "plan.json").read_text())
    np.testing.assert_array_equal(plan["robot"]["T_world_base"], sidecar_base(CHANNEL))


def test_the_base_comes_from_base_then_settings_then_sidecar(tmp_path):
    assert _inputs("plan", str(CHANNEL), "--out", "x").base_source == "channel.base.json"
    given = _inputs("plan", str(CHANNEL), "--out", "x", "--base", "0.1", "0.2", "0.3", "90")
    np.testing.assert_allclose(given.T_world_base, base_pose(0.1, 0.2, 0.3, np.pi / 2))
    assert given.base_source == "--base"
    T = base_pose(-0.5, 0.1, 0.0, 0.2)
    settings = write_settings(Settings(T_world_base=T), tmp_path / "s.json")
    for command in ("plan", "poses"):
        argv = [command, str(CHANNEL), "--settings", str(settings)] + (["--out", "x"] if command == "plan" else [])
        chosen = _inputs(*argv)
        np.testing.assert_allclose(chosen.T_world_base, T)
        assert chosen.base_source == "the settings file s.json"


def test_without_sidecar_every_command_places_the_robot_as_the_app_does():
    chosen = _inputs("poses", str(BEAMS))
    assert chosen.base_source.startswith("the automatic placement")
    session = Session(lambda p: None, lambda title, message: None)
    session.submit(Request(cloud_path=BEAMS))
    assert session.wait_idle(300)
    np.testing.assert_array_equal(session.T_world_base, chosen.T_world_base)
    assert chosen.slds is not None  # made to place the robot, kept for the command


def test_a_base_asked_for_before_any_cloud_is_the_first_cloud_s_only():
    """`sldseg serve --settings` applies the file before the first cloud opens."""
    published = []
    session = Session(published.append, lambda title, message: None)
    T = base_pose(-0.55, 0.05, 0.0, 0.1)
    session.submit(Request(T_world_base=T))
    session.submit(Request(cloud_path=CHANNEL))
    assert session.wait_idle(300)
    np.testing.assert_array_equal(published[-1].T_world_base, T)
    session.submit(Request(cloud_path=BEAMS))  # a second cloud does not inherit it
    assert session.wait_idle(300)
    assert not np.allclose(published[-1].T_world_base, T)
