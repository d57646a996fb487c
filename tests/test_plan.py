"""Blasting plans and their one cost model, each checked against code of its own: coverage, the
stream rule, costs recomputed by hand, joint limits, timing, and the plans' relations."""

from __future__ import annotations

import numpy as np
import pytest

from sldseg.core.params import Params
from sldseg.core.plans.cost import plan_cost, ptp_times
from sldseg.core.plans.plan import (
    SEGMENT_PLANS,
    SLD_PLANS,
    PlanError,
    PlanParams,
    Run,
    boustrophedon,
    follow_graph,
    link_runs,
    plan_blasting,
    shortest_boustrophedon,
)
from sldseg.core.segments.clustering import ISOLATED, NO_POSE, segment_slds

#: The KR16-2's joint velocity limits (rad/s), as its URDF gives them.
VELOCITY = np.array([2.7227, 2.7227, 2.7227, 5.7596, 5.7596, 10.7338])
PARAMS = Params()


def make_plan(centres, normals, q, labels, edges=None, optimise=True, **plan_params):
    return plan_blasting(centres, normals, q, labels, PARAMS, VELOCITY, PlanParams(**plan_params), edges=edges,
                         optimise=optimise)


def b_edges(centres, normals, q, params=PARAMS):
    from sldseg.core.segments.graphs import combined_edges, pair_criteria

    return combined_edges(pair_criteria(centres, normals, q, params.tau_d), params)


def two_walls(rng: np.random.Generator):
    """Two parallel walls 0.5 m apart in x, SLDs 4 cm apart, poses smooth over each wall."""
    g = np.arange(0.0, 0.6, 0.04)
    yy, zz = np.meshgrid(g, g)
    wall = np.c_[np.zeros(yy.size), yy.ravel(), zz.ravel()]
    centres = np.vstack([wall, wall + [0.5, 0.0, 0.0]])
    normals = np.vstack([np.tile([1.0, 0, 0], (len(wall), 1)), np.tile([-1.0, 0, 0], (len(wall), 1))])
    side = np.r_[np.zeros(len(wall)), np.ones(len(wall))]
    q = np.c_[side * 1.5 + centres[:, 1], centres[:, 2], centres[:, 1] * 0.5, side, -side, centres[:, 2]]
    q = q + rng.normal(0.0, 0.002, q.shape)
    return centres, normals, q


def test_boustrophedon_rows_alternate_direction():
    g = np.arange(5) * 0.04
    xx, yy = np.meshgrid(g * 2.0, g)  # longer along x: rows run along x
    centres = np.c_[xx.ravel(), yy.ravel(), np.zeros(xx.size)]
    order = boustrophedon(centres, np.arange(len(centres)), row_spacing=0.04)
    path = centres[order]
    rows = np.round(path[:, 1] / 0.04).astype(int)
    assert (np.diff(rows) >= 0).all() or (np.diff(rows) <= 0).all()
    steps = np.diff(path[:, 0])
    same_row = np.diff(rows) == 0
    directions = np.sign(steps[same_row]).reshape(5, 4)
    assert (directions == directions[:, :1]).all()
    assert (directions[1:, 0] == -directions[:-1, 0]).all()
    # Consecutive rows join at the same end: every step is one grid spacing.
    expected = ([0.08] * 4 + [0.04]) * 4 + [0.08] * 4
    assert np.allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), expected)


def hand_cost(centres, normals, q, order, on, pp=PlanParams(), radius=PARAMS.radius):
    """The cost model written out step by step, without the library's vectorised code."""
    acc = VELOCITY / pp.acceleration_time
    out = dict(on_travel=0.0, off_travel=0.0, halts=0, blast=np.zeros(6), link=np.zeros(6), changes=0,
               blasting=2 * radius / pp.spot_speed, linking=0.0)
    for k in range(1, len(order)):
        a, b = order[k - 1], order[k]
        dist = float(np.linalg.norm(centres[b] - centres[a]))
        dq = np.abs(q[b] - q[a])
        out["changes"] += int(dq.max() > pp.configuration_change)
        if on[k]:
            out["on_travel"] += dist
            out["blast"] += dq
            out["blasting"] += max(dist / pp.spot_speed, max(dq / VELOCITY))
        else:
            out["halts"] += 1
            out["off_travel"] += dist
            out["link"] += dq
            out["blasting"] += 2 * radius / pp.spot_speed
            times = []
            for d, v, a in zip(dq, VELOCITY, acc):
                times.append(d / v + v / a if d >= v * v / a else 2 * np.sqrt(d / a))
            out["linking"] += max(times)
    out["on_travel"] += (out["halts"] + 1) * 2 * radius
    out["cycle"] = out["blasting"] + out["linking"] + out["halts"] * pp.halt_overhead
    out["abrasive"] = out["blasting"] * pp.spot_speed * pp.abrasive_per_metre
    return out


def rule_by_hand(centres, normals, q, a, b, params=PARAMS) -> bool:
    """Section 3.1's d, p and q criteria for one step, from the equations."""
    d = np.linalg.norm(centres[b] - centres[a])
    na, nb = normals[a], normals[b]
    cos = abs(na @ nb)
    if cos < 1e-12:
        return False
    t_b = abs((centres[a] - centres[b]) @ na) / cos  # b's normal line to a's plane (equation 16)
    t_a = abs((centres[b] - centres[a]) @ nb) / cos
    p = 0.5 * (t_a + t_b)
    return bool(d <= params.tau_d and p <= params.tau_p and np.all(np.abs(q[b] - q[a]) <= params.tau_q))


@pytest.fixture(scope="module")
def walls_plan():
    rng = np.random.default_rng(0)
    centres, normals, q = two_walls(rng)
    q[[3, 200]] = np.nan
    q[::7, 0] += 0.5  # some neighbours' poses differ past τq1: the rule must halt there
    labels = segment_slds(centres, normals, q, PARAMS)
    labels[17] = ISOLATED  # force one isolated SLD
    return centres, normals, q, labels, make_plan(centres, normals, q, labels, b_edges(centres, normals, q))


def test_every_plan_visits_every_posed_sld_exactly_once(walls_plan):
    centres, normals, q, labels, plan = walls_plan
    assert tuple(plan.schedules) == SLD_PLANS  # no passes given: no pass plan
    posed = np.flatnonzero(labels != NO_POSE)
    for s in plan.schedules.values():
        assert np.array_equal(np.sort(s.order), posed), s.name
    blasted = np.concatenate([r.sld_ids for r in plan.runs])
    assert np.array_equal(blasted, plan.chosen.order)


def test_every_cost_adds_up_by_hand(walls_plan):
    centres, normals, q, labels, plan = walls_plan
    for s in plan.schedules.values():
        c, ref = s.cost, hand_cost(centres, normals, q, s.order, s.stream_on)
        assert c.stream_on_travel_m == pytest.approx(ref["on_travel"]), s.name
        assert c.stream_off_travel_m == pytest.approx(ref["off_travel"])
        assert c.halts == ref["halts"] and c.runs == ref["halts"] + 1
        assert np.allclose(c.joint_blasting_rad, ref["blast"]) and np.allclose(c.joint_linking_rad, ref["link"])
        assert c.configuration_changes == ref["changes"]
        assert c.blasting_time_s == pytest.approx(ref["blasting"])
        assert c.linking_time_s == pytest.approx(ref["linking"])
        assert c.cycle_time_s == pytest.approx(ref["cycle"])
        assert c.abrasive_kg == pytest.approx(ref["abrasive"])
        assert s.t_s[-1] == pytest.approx(c.cycle_time_s)


def test_the_stream_is_on_exactly_where_the_rule_allows_in_every_plan(walls_plan):
    centres, normals, q, labels, plan = walls_plan
    for s in plan.schedules.values():
        assert not s.stream_on[0]
        by_hand = [rule_by_hand(centres, normals, q, a, b) for a, b in zip(s.order[:-1], s.order[1:])]
        assert s.stream_on[1:].tolist() == by_hand, s.name
    assert plan.before.halts > 0  # the baseline obeys the rule too, so its halts are counted


def test_moves_keep_the_joint_velocity_limits_and_blasting_runs_at_the_spot_speed(walls_plan):
    centres, normals, q, labels, plan = walls_plan
    pp = PlanParams()
    first_disc = 2 * PARAMS.radius / pp.spot_speed
    for s in plan.schedules.values():
        dt = np.diff(s.t_s)
        dist = np.linalg.norm(np.diff(centres[s.order], axis=0), axis=1)
        dq = np.abs(np.diff(q[s.order], axis=0))
        on = s.stream_on[1:]
        assert np.allclose(dt[on], dist[on] / pp.spot_speed)  # no step here is joint-bound
        moving = dt[~on] - pp.halt_overhead - first_disc
        assert np.all(moving > 0)
        assert np.all(dq[~on] <= VELOCITY * moving[:, None] + 1e-9)  # mean speed within the limit
        assert np.all(dq[on] <= VELOCITY * dt[on][:, None] + 1e-9)


def test_ptp_times_are_the_slowest_joints_time_optimal_trapezoid():
    rng = np.random.default_rng(3)
    v, a = VELOCITY, VELOCITY / 0.5

    def reach(t, vj, aj):
        """Farthest a joint gets from rest to rest in time t within its limits (bang-coast-bang)."""
        return vj * (t - vj / aj) if t >= 2 * vj / aj else aj * t * t / 4

    for d in rng.uniform(0.0, 3.0, (40, 6)) * rng.integers(0, 2, (40, 6)):
        t = ptp_times(d[None], v, a)[0]
        reaches = np.array([reach(t, vj, aj) for vj, aj in zip(v, a)])
        assert np.all(reaches >= d - 1e-9)  # every joint can make its move in t
        if d.any():
            assert np.isclose(reaches, d).any()  # and the slowest one needs all of it
        else:
            assert t == 0.0


def test_segmenting_two_walls_saves_cycle_time_and_halts():
    centres, normals, q = two_walls(np.random.default_rng(1))
    labels = segment_slds(centres, normals, q, PARAMS)
    assert labels.max() + 1 == 2 and (labels >= 0).all()
    plan = make_plan(centres, normals, q, labels, b_edges(centres, normals, q))
    assert plan.after.cycle_time_s < plan.before.cycle_time_s
    assert plan.after.halts < plan.before.halts
    assert plan.default in SEGMENT_PLANS
    assert plan.after.cycle_time_s == min(plan.schedules[n].cost.cycle_time_s for n in SEGMENT_PLANS)


def random_patches(rng: np.random.Generator):
    """A few flat patches of SLDs 4 cm apart, tilted at random, with smooth poses on each."""
    centres, normals, q = [], [], []
    for _ in range(rng.integers(2, 5)):
        u, v = np.meshgrid(np.arange(rng.integers(3, 8)) * 0.04, np.arange(rng.integers(3, 8)) * 0.04)
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        local = np.c_[u.ravel(), v.ravel(), np.zeros(u.size)]
        centres.append(local @ R.T + rng.uniform(-0.6, 0.6, 3))
        normals.append(np.tile(R[:, 2], (u.size, 1)))
        q.append(rng.uniform(-1.5, 1.5, 6) + np.c_[u.ravel(), v.ravel(), u.ravel(), v.ravel(), u.ravel(), u.ravel()])
    return np.vstack(centres), np.vstack(normals), np.vstack(q)


def test_the_optimised_segment_plan_is_never_slower_than_the_boustrophedon_on_random_sld_sets():
    for seed in range(12):
        centres, normals, q = random_patches(np.random.default_rng(seed))
        labels = segment_slds(centres, normals, q, PARAMS)
        plan = make_plan(centres, normals, q, labels, b_edges(centres, normals, q), optimiser_time_limit=0.2)
        a, c = plan.schedules["boustrophedon"].cost, plan.schedules["segments_optimised"].cost
        assert c.cycle_time_s <= a.cycle_time_s + 1e-9, seed
        assert c.cycle_time_s <= plan.schedules["segments_boustrophedon"].cost.cycle_time_s + 1e-9, seed


def test_a_fast_plan_leaves_out_only_the_optimised_orders(walls_plan):
    centres, normals, q, labels, full = walls_plan
    fast = make_plan(centres, normals, q, labels, b_edges(centres, normals, q), optimise=False)
    assert not fast.optimised and full.optimised
    assert set(fast.schedules) == set(SLD_PLANS) - {"segments_optimised", "optimised_no_segments"}
    for name, s in fast.schedules.items():
        assert np.array_equal(s.order, full.schedules[name].order)


def test_linking_reverses_a_run_entered_from_its_end():
    q = np.zeros((4, 6))
    q[:, 0] = [0.0, 1.0, 3.0, 1.1]  # run A ends at 1.0; run B = [2, 3] is nearer from its end (1.1)
    runs = link_runs([Run(0, np.array([0, 1])), Run(1, np.array([2, 3]))], q)
    assert runs[1].sld_ids.tolist() == [3, 2]
    order = np.concatenate([r.sld_ids for r in runs])
    on = np.array([False, True, False, True])
    m = plan_cost(order, on, np.zeros((4, 3)), q, PlanParams().rates(0.04, VELOCITY))
    assert m.joint_linking_rad[0] == pytest.approx(0.1)
    assert m.joint_blasting_rad[0] == pytest.approx(1.0 + 1.9)


def test_bad_inputs_are_refused():
    with pytest.raises(PlanError, match="must agree"):
        plan_blasting(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((2, 6)), np.zeros(3, dtype=int), PARAMS, VELOCITY)
    with pytest.raises(PlanError, match="needs a finite pose"):
        plan_blasting(np.zeros((1, 3)), np.ones((1, 3)), np.full((1, 6), np.nan), np.array([0]), PARAMS, VELOCITY)
    with pytest.raises(PlanError, match="spot_speed must be positive"):
        PlanParams(spot_speed=0.0)
    with pytest.raises(PlanError, match="halt_overhead"):
        PlanParams(halt_overhead=-1.0)


def test_the_shortest_boustrophedon_is_kept_for_baseline_and_segments():
    # A 10 × 3 grid, 4 cm apart: rows along the long side are shorter than across it.
    g = np.arange(10) * 0.04
    xx, yy = np.meshgrid(g, np.arange(3) * 0.04)
    centres = np.c_[xx.ravel(), yy.ravel(), np.zeros(xx.size)]
    ids = np.arange(len(centres))
    candidates = [boustrophedon(centres, ids, s, axis) for s in (0.04, 0.06, 0.08) for axis in (0, 1)]
    travel = [np.linalg.norm(np.diff(centres[c], axis=0), axis=1).sum() for c in candidates]
    best = shortest_boustrophedon(centres, ids, (0.04, 0.06, 0.08))
    assert np.linalg.norm(np.diff(centres[best], axis=0), axis=1).sum() == pytest.approx(min(travel))
    assert min(travel) < max(travel)
    assert sorted(best.tolist()) == ids.tolist()


def test_kd_tree_linking_equals_the_brute_force_greedy():
    # Joint angles within ±1.5 rad: wrapping a 'continuous' joint changes no difference, so the
    # brute-force search (taken when a joint is continuous) is a reference for the KD-tree one.
    rng = np.random.default_rng(4)
    q = rng.uniform(-1.5, 1.5, (900, 6))
    runs = [Run(-1, np.array([k])) for k in range(700)]
    runs += [Run(s, np.arange(700 + 20 * s, 720 + 20 * s)) for s in range(10)]
    tree = link_runs(runs, q)
    brute = link_runs(runs, q, continuous=np.array([False] * 5 + [True]))
    assert [r.sld_ids.tolist() for r in tree] == [r.sld_ids.tolist() for r in brute]
    assert sorted(int(k) for r in tree for k in r.sld_ids) == list(range(900))


def test_the_walk_follows_the_graph_instead_of_the_row_order():
    from scipy.sparse import coo_matrix

    # A chain 0-1-2-3-4 along x, visited in a scrambled row order: the walk needs no jump.
    centres = np.c_[np.arange(5) * 0.04, np.zeros(5), np.zeros(5)]
    g = coo_matrix((np.ones(4), ([0, 1, 2, 3], [1, 2, 3, 4])), shape=(5, 5)).tocsr()
    g = (g + g.T).tocsr()
    assert follow_graph(np.array([0, 2, 4, 1, 3]), centres, g.indptr, g.indices).tolist() == [0, 1, 2, 3, 4]
    # Two separate chains: one jump, to the first unvisited SLD of the given order.
    g2 = coo_matrix((np.ones(2), ([0, 3], [1, 4])), shape=(5, 5)).tocsr()
    g2 = (g2 + g2.T).tocsr()
    assert follow_graph(np.array([0, 3, 2, 1, 4]), centres, g2.indptr, g2.indices).tolist() == [0, 1, 3, 4, 2]


def held_karp_runs(C: np.ndarray, runs: list[np.ndarray]) -> float:
    """Least linking cost over every order and direction of ``runs`` (fixed inner order), exactly,
    by dynamic programming over (set of runs done, last run, its direction)."""
    R = len(runs)
    ends = [(r[0], r[-1]) for r in runs]  # direction 0 enters at r[0] and leaves at r[-1]
    best = {(1 << k, k, d): 0.0 for k in range(R) for d in (0, 1)}
    for mask in range(1, 1 << R):
        for k in range(R):
            for d in (0, 1):
                here = best.get((mask, k, d))
                if here is None:
                    continue
                exit_ = ends[k][1 - d]
                for m in range(R):
                    if mask & (1 << m):
                        continue
                    for e in (0, 1):
                        key = (mask | (1 << m), m, e)
                        value = here + C[exit_, ends[m][e]]
                        if value < best.get(key, np.inf):
                            best[key] = value
    full = (1 << R) - 1
    return min(v for (mask, _, _), v in best.items() if mask == full)


def test_runs_are_ordered_and_entered_within_one_percent_of_the_exact_optimum():
    from sldseg.core.plans.plan import optimised_segments

    for seed in range(20):
        rng = np.random.default_rng(seed)
        sizes = rng.integers(1, 4, rng.integers(2, 9))  # up to 8 runs of 1-3 SLDs (inner order kept)
        n = int(sizes.sum())
        points = rng.uniform(0.0, 1.0, (n, 3))
        C = np.linalg.norm(points[:, None] - points[None], axis=2) * rng.uniform(5, 50)
        ids = np.split(rng.permutation(n), np.cumsum(sizes)[:-1])
        pieces = [Run(k, r) for k, r in enumerate(ids) if len(r) > 1]
        singles = [Run(ISOLATED, r) for r in ids if len(r) == 1]
        order = optimised_segments(pieces, singles, lambda s, C=C: C[np.ix_(s, s)], time_limit=0.3)
        assert sorted(order.tolist()) == list(range(n))
        pos = np.argsort(order)
        for r in ids:  # each run in one piece, forwards or backwards
            assert np.abs(np.diff(pos[r])).tolist() == [1] * (len(r) - 1)
        inner = sum(C[r[:-1], r[1:]].sum() for r in ids)
        total = C[order[:-1], order[1:]].sum()
        assert total <= inner + held_karp_runs(C, [r for r in (p.sld_ids for p in pieces + singles)]) * 1.01 + 1e-9
