"""Analytic test surfaces: points sampled with Gaussian noise, and their exact normals.

Each sampler returns ``(points, normal_at)``: (n, 3) noisy points and a function giving the
true outward unit normal at (k, 3) query positions.
"""

from __future__ import annotations

import numpy as np

DENSITY = 10_000.0  # points per square metre, about 1 cm spacing, like a fused scan
NOISE = 0.002  # m, the 2 mm Gaussian noise


def _noisy(points: np.ndarray, normals: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    return points + normals * rng.normal(0.0, noise, size=(len(points), 1))


def plane(rng: np.random.Generator, size: float = 1.0, noise: float = NOISE):
    """Square z = 0 patch of side ``size`` (m), normal +z."""
    n = int(DENSITY * size * size)
    xy = rng.uniform(0.0, size, (n, 2))
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    pts = _noisy(np.c_[xy, np.zeros(n)], up, rng, noise)
    return pts, lambda q: np.tile([0.0, 0.0, 1.0], (len(q), 1))


def cylinder(rng: np.random.Generator, radius: float = 0.3, length: float = 0.6, noise: float = NOISE):
    """Open cylinder about the z axis, normals radially outward."""
    n = int(DENSITY * 2.0 * np.pi * radius * length)
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    radial = np.c_[np.cos(a), np.sin(a), np.zeros(n)]
    pts = _noisy(np.c_[radius * radial[:, :2], rng.uniform(0.0, length, n)], radial, rng, noise)

    def normal_at(q: np.ndarray) -> np.ndarray:
        r = np.c_[q[:, :2], np.zeros(len(q))]
        return r / np.linalg.norm(r, axis=1, keepdims=True)

    return pts, normal_at


def sphere(rng: np.random.Generator, radius: float = 0.4, noise: float = NOISE):
    """Sphere about the origin, normals outward."""
    n = int(DENSITY * 4.0 * np.pi * radius * radius)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = _noisy(radius * d, d, rng, noise)
    return pts, lambda q: q / np.linalg.norm(q, axis=1, keepdims=True)


def box_corner(rng: np.random.Generator, size: float = 0.5, noise: float = NOISE):
    """Inside corner of a box: the faces x = 0, y = 0, z = 0 of the cube [0, size]³.

    Normals point into the cube (+x, +y, +z), the side a scanner inside would see.
    ``normal_at`` gives the normal of the nearest face.
    """
    per_face = int(DENSITY * size * size)
    faces = []
    for axis in range(3):
        p = rng.uniform(0.0, size, (per_face, 3))
        p[:, axis] = 0.0
        nrm = np.zeros((per_face, 3))
        nrm[:, axis] = 1.0
        faces.append(_noisy(p, nrm, rng, noise))
    pts = np.concatenate(faces)

    def normal_at(q: np.ndarray) -> np.ndarray:
        out = np.zeros((len(q), 3))
        out[np.arange(len(q)), np.argmin(np.abs(q), axis=1)] = 1.0
        return out

    return pts, normal_at


def distance_to_box_edges(q: np.ndarray) -> np.ndarray:
    """(k,) distance of points near the box corner's faces to the nearest of its 3 edges (m)."""
    a = np.abs(q)
    return np.sort(a, axis=1)[:, 1]  # the second-smallest coordinate: distance to the other face
