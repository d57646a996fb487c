"""Graph building and clustering at 2k, 20k and 200k SLDs, and re-thresholding cached pairs.

SLDs come from ``generate_slds`` on corrugated sheets (so they are ordered and spaced as real
ones are); their poses are a smooth function of position plus 0.01 rad noise, because solving
200k poses is not what this measures. The peer is the same computation written as plain
vectorised numpy (fancy-indexed gathers, einsum) around the same KD-tree query and
``connected_components``: ratios above 1 mean ours is faster.

    .venv/bin/python bench/bench_graphs.py [--sizes 2000 20000 200000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sldseg.core.clouds.sld import generate_slds
from sldseg.core.params import Params
from sldseg.core.plans.plan import plan_blasting
from sldseg.core.segments.clustering import cluster
from sldseg.core.segments.graphs import combined_edges, pair_criteria

PARAMS = Params()
POINTS_PER_SLD = 16.1  # measured on the corrugated sheet of bench_sld at 1 cm spacing


def corrugated_sheet(n_slds: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """(n, 3) points of a square corrugated sheet (1 cm spacing, 0.3 m pitch) that gives about
    n_slds SLDs at Table 1's μ, drawn from ``rng``, and its side (m)."""
    n = int(n_slds * POINTS_PER_SLD)
    side = np.sqrt(n / 10_000.0)
    xy = rng.uniform(0.0, side, (n, 2))
    z = 0.05 * np.sin(2.0 * np.pi * xy[:, 0] / 0.3) + rng.normal(0.0, 0.002, n)
    return np.c_[xy, z], side


def sld_set(n_slds: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    points, side = corrugated_sheet(n_slds, rng)
    slds = generate_slds(points, None, PARAMS)
    c = slds.centres
    q = np.c_[c[:, 0] / side, c[:, 1] / side, c[:, 2] * 4, np.sin(c[:, 0]), np.cos(c[:, 1]), c[:, 0] * 0.1]
    return slds.centres, slds.normals, q + rng.normal(0.0, 0.01, q.shape)


def numpy_peer(centres, normals, q, params):
    """The same graphs and clusters in plain vectorised numpy."""
    pairs = cKDTree(centres).query_pairs(params.tau_d, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    ni, nj = normals[i], normals[j]
    cos = np.einsum("ij,ij->i", ni, nj)
    delta = centres[j] - centres[i]
    with np.errstate(divide="ignore", invalid="ignore"):
        p = 0.5 * (np.abs(np.einsum("ij,ij->i", delta, ni)) + np.abs(np.einsum("ij,ij->i", delta, nj))) / np.abs(cos)
    keep = (p <= params.tau_p) & np.all(np.abs(q[i] - q[j]) <= np.array(params.tau_q), axis=1)
    graph = coo_matrix((np.ones(keep.sum(), dtype=np.int8), (i[keep], j[keep])), shape=(len(centres),) * 2)
    return connected_components(graph.tocsr(), directed=False)[1]


def best_of(repeats: int, fn):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[2_000, 20_000, 200_000])
    args = parser.parse_args()
    warm = sld_set(500)
    pair_criteria(*warm, PARAMS.tau_d)

    print(f"τd = {PARAMS.tau_d} m, combined graphs {PARAMS.combine}; best of 3 runs (1 at 200k)")
    print(f"{'SLDs':>7} {'pairs':>9} {'build+cluster s':>15} {'numpy peer s':>12} {'ratio':>6} {'segments':>8}")
    for n in args.sizes:
        centres, normals, q = sld_set(n)
        repeats = 3 if len(centres) < 100_000 else 1

        def ours(centres=centres, normals=normals, q=q):
            crit = pair_criteria(centres, normals, q, PARAMS.tau_d)
            return crit, cluster(crit.n, *combined_edges(crit, PARAMS))

        t_ours, (crit, labels) = best_of(repeats, ours)
        t_peer, peer_labels = best_of(
            repeats, lambda centres=centres, normals=normals, q=q: numpy_peer(centres, normals, q, PARAMS))
        print(f"{len(centres):>7} {len(crit.i):>9} {t_ours:>15.3f} {t_peer:>12.3f} {t_peer / t_ours:>6.1f} "
              f"{labels.max() + 1:>8}")

    centres, normals, q = sld_set(args.sizes[0])
    crit = pair_criteria(centres, normals, q, 0.3)
    tweaked = Params(tau_d=0.15, tau_p=0.03)
    t_re, labels = best_of(20, lambda: cluster(crit.n, *combined_edges(crit, tweaked)))
    t_plan, _ = best_of(5, lambda: plan_blasting(centres, normals, q, labels, PARAMS, np.full(6, 3.0), optimise=False))
    t_fresh, _ = best_of(5, lambda: cluster(len(centres),
                                            *combined_edges(pair_criteria(centres, normals, q, 0.15), tweaked)))
    print(f"re-threshold {len(centres)} SLDs with cached pairs and re-cluster: {t_re * 1000:.1f} ms "
          f"(rebuilding the pairs too: {t_fresh * 1000:.1f} ms, ratio {t_fresh / t_re:.1f}); "
          f"the fast plans after it (velocity limits 3 rad/s): {t_plan * 1000:.1f} ms")


if __name__ == "__main__":
    main()
