"""Params: the paper's Table 1 in SI units, and refusal of nonsense."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sldseg.core.params import Params, ParamsError


def test_defaults_are_table_1_in_si_units():
    p = Params()
    assert p.radius == pytest.approx(0.040)
    assert p.n_min == 8
    assert p.tau_theta == pytest.approx(5.0 * math.pi / 180.0)
    assert p.tau_d == pytest.approx(0.200)
    assert p.tau_p == pytest.approx(0.050)
    assert p.tau_q_deg == pytest.approx((9.0, 10.0, 13.0, 20.0, 20.0, 120.0))


def test_voxel_size_follows_the_sqrt3_rule():
    for mu in (0.01, 0.04, 0.1):
        p = Params(radius=mu)
        assert p.radius >= math.sqrt(3.0) * p.voxel_size - 1e-15
        assert p.voxel_size == pytest.approx(mu / math.sqrt(3.0))


def test_params_are_frozen_and_replace_rederives_the_voxel():
    p = Params()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.radius = 0.1  # type: ignore[misc]
    q = dataclasses.replace(p, radius=0.08)
    assert q.voxel_size == pytest.approx(0.08 / math.sqrt(3.0))


def test_tau_q_accepts_any_sequence_and_stores_a_tuple():
    p = Params(tau_q=[0.1] * 6)
    assert p.tau_q == (0.1,) * 6
    assert hash(p) == hash(Params(tau_q=(0.1,) * 6))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"radius": -0.04}, "radius must be a positive"),
        ({"radius": 0.0}, "radius must be a positive"),
        ({"radius": float("nan")}, "radius must be a positive"),
        ({"radius": "big"}, "radius must be a number"),
        ({"n_min": 2}, "n_min must be an integer of at least 3"),
        ({"n_min": 8.5}, "n_min must be an integer"),
        ({"tau_q": (0.1,) * 5}, r"tau_q needs one threshold per joint \(6\), got 5"),
        ({"tau_q": (0.1, 0.1, 0.1, -0.1, 0.1, 0.1)}, r"tau_q\[joint 4\] must be a positive"),
        ({"tau_theta": 4.0}, "tau_theta is an angle in radians"),
        ({"tau_d": -1.0}, "tau_d must be a positive"),
        ({"tau_p": 0.0}, "tau_p must be a positive"),
        ({"min_planarity": 0.5}, "min_planarity is a ratio"),
        ({"seed_attempts": 0}, "seed_attempts must be an integer from 1 to 1000"),
        ({"seed": -1}, "seed must be a non-negative integer"),
        ({"seed_attempts": 1_000_000}, "seed_attempts must be an integer from 1 to 1000"),  # it tried 9.9 GiB
        ({"radius": 1e-9}, r"radius \(μ\) must be at least 1 mm"),  # it tried 16.5 GiB
        ({"dose": 0.1}, "dose is a multiple of the nominal target, from 0.25 to 4"),
        ({"dose": float("nan")}, "dose must be a positive"),
    ],
)
def test_nonsense_is_refused_with_a_clear_message(kwargs, message):
    with pytest.raises(ParamsError, match=message):
        Params(**kwargs)
