"""Hostile and silently-wrong cloud input: lying headers, compression bombs, 2-D points, overflowing
coordinates, mis-named files, sparse meshes and near-empty results (issue 12)."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sldseg.core.clouds.cloud import CloudError, load_cloud
from sldseg.core.clouds.hints import sparse_result_hint
from sldseg.core.clouds.sld import SLDError, generate_slds
from sldseg.core.params import Params
from tests.test_cloud import write_stl

MB = 1024**2


def err(path: Path, problem: str) -> str:
    return re.escape(str(path)) + ".*" + problem


# ---------------------------------------------------------------------------------- bounded memory


def lying_las(path: Path, claimed: int = 10**8) -> Path:
    """A real ~300 KB LAS 1.4 file whose header claims ``claimed`` points."""
    import laspy

    pts = np.random.default_rng(0).uniform(0.0, 1.0, (10_000, 3))
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = [1e-4] * 3, [0.0, 0.0, 0.0]
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts.T
    las.write(path)
    data = bytearray(path.read_bytes())
    data[247:255] = struct.pack("<Q", claimed)  # LAS 1.4: 64-bit number of point records
    path.write_bytes(bytes(data))
    return path


def npz_bomb(path: Path, unpacked: int = 1024**3) -> Path:
    """An .npz whose 'points' member deflates from a few hundred KB to ``unpacked`` bytes of zeros."""
    n = unpacked // 24
    header = {"descr": "<f8", "fortran_order": False, "shape": (n, 3)}
    chunk = bytes(16 * MB)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z, z.open("points.npy", "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(f, header)
        left = n * 24
        while left:
            f.write(chunk[: min(left, len(chunk))])
            left -= min(left, len(chunk))
    return path


def lying_pcd(path: Path, claimed: int = 10**8) -> Path:
    """A binary_compressed PCD of 2000 points whose header claims ``claimed``."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(0, 1, (2000, 3))))
    o3d.io.write_point_cloud(str(path), pcd, compressed=True)
    data = path.read_bytes()
    cut = data.index(b"DATA")
    head = data[:cut].replace(b"WIDTH 2000", f"WIDTH {claimed}".encode()).replace(b"POINTS 2000",
                                                                                   f"POINTS {claimed}".encode())
    path.write_bytes(head + data[cut:])
    return path


def lying_ply(path: Path, claimed: int = 10**8) -> Path:
    pts = np.random.default_rng(0).uniform(0, 1, (10_000, 3))
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {claimed}\n"
    head += "property double x\nproperty double y\nproperty double z\nend_header\n"
    path.write_bytes(head.encode() + pts.tobytes())
    return path


_MEASURE = """
import json, resource, sys, tracemalloc
import laspy, numpy, open3d, pye57, scipy  # imported before the baseline
from sldseg.core.clouds.cloud import CloudError, load_cloud
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
tracemalloc.start()
try:
    load_cloud(sys.argv[1])
    message = None
except CloudError as e:
    message = str(e)
peak = tracemalloc.get_traced_memory()[1]
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"message": message, "traced": peak, "rss": (after - before) * 1024}))
"""


def load_in_subprocess(path: Path) -> dict:
    """load_cloud(path) in a fresh interpreter: its message, traced peak and extra peak RSS (bytes)."""
    run = subprocess.run([sys.executable, "-c", _MEASURE, str(path)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    ("make", "name", "problem"),
    [
        (lying_las, "lie.las", "declares 100000000 points"),
        (npz_bomb, "bomb.npz", "compression bomb"),
        (lying_pcd, "lie.pcd", "truncated PCD file.*100000000 points"),
        (lying_ply, "lie.ply", "truncated PLY file.*100000000 vertices"),
    ],
)
def test_lying_headers_and_bombs_fail_in_bounded_memory(tmp_path, make, name, problem):
    path = make(tmp_path / name)
    assert path.stat().st_size < 2 * MB
    out = load_in_subprocess(path)
    assert out["message"] is not None and re.search(err(path, problem), out["message"]), out
    assert out["traced"] < 100 * MB and out["rss"] < 100 * MB, out


# ------------------------------------------------------------------------- silently wrong input


def test_ply_without_z_is_refused(tmp_path):
    p = tmp_path / "flat.ply"
    pts = np.random.default_rng(0).uniform(0, 1, (50, 2))
    p.write_text("ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\nend_header\n"
                 + "".join(f"{x} {y}\n" for x, y in pts))
    with pytest.raises(CloudError, match=err(p, "PLY vertex element has no 'z' property")):
        load_cloud(p)


def test_pcd_without_z_is_refused(tmp_path):
    p = tmp_path / "flat.pcd"
    p.write_text("VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 10\nHEIGHT 1\nPOINTS 10\nDATA ascii\n"
                 + "".join(f"{k} {k * 2}\n" for k in range(10)))
    with pytest.raises(CloudError, match=err(p, "PCD FIELDS.*no 'z'")):
        load_cloud(p)


def test_coordinates_that_overflow_voxel_keys_are_refused(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 1.0, (500, 3)) * [1.0, 1.0, 0.0] * 1e300
    p = tmp_path / "huge.xyz"
    np.savetxt(p, pts)
    cloud = load_cloud(p)  # finite, so it loads
    with pytest.raises(SLDError, match="cannot be voxelised at μ = 0.04 m.*too large for voxels"):
        generate_slds(cloud.points, cloud.normals, Params())
    assert issubclass(SLDError, ValueError)


def test_coordinates_too_coarse_for_the_voxels_are_refused():
    pts = np.random.default_rng(0).uniform(0.0, 1.0, (500, 3)) * [1.0, 1.0, 0.0] + 1e15  # float64 step 0.125 m
    with pytest.raises(SLDError, match="cannot be voxelised.*float64 resolution"):
        generate_slds(pts, None, Params())


def test_cli_exits_non_zero_on_overflowing_coordinates(tmp_path, capsys):
    from sldseg.app.cli import main

    p = tmp_path / "huge.xyz"
    np.savetxt(p, np.random.default_rng(0).uniform(0.0, 1.0, (500, 3)) * [1e300, 1e300, 0.0])
    assert main(["slds", str(p)]) == 2
    assert "cannot be voxelised" in capsys.readouterr().err


@pytest.mark.parametrize("ext", [".npy", ".npz", ".las", ".laz"])
def test_a_png_renamed_is_named(tmp_path, ext):
    p = tmp_path / f"photo{ext}"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    with pytest.raises(CloudError, match=err(p, f"cannot read {ext[1:].upper()} file: it is not one.*PNG image")):
        load_cloud(p)


def test_npy_with_lying_shape_is_refused(tmp_path):
    p = tmp_path / "lie.npy"
    np.save(p, np.zeros((100, 3)))
    data = p.read_bytes().replace(b"(100, 3)", b"(10000000000, 3)")  # header is space-padded
    p.write_bytes(data)
    with pytest.raises(CloudError, match=err(p, r"declares a float64 array of shape \(10000000000, 3\)")):
        load_cloud(p)


# -------------------------------------------------------------------------------- meshes sampled


def box_mesh(size=(1.0, 1.0, 0.01)) -> tuple[np.ndarray, np.ndarray]:
    """A box's 8 corners and 12 triangles, counter-clockwise seen from outside."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float) * size
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6)]  # corner 4x + 2y + z
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return corners, np.array(tris)


def test_cad_plate_stl_is_sampled_on_both_faces(tmp_path):
    verts, tris = box_mesh()
    p = write_stl(tmp_path / "plate.stl", verts, tris)
    params = Params()
    c = load_cloud(p, n_min=params.n_min, radius=params.radius)
    assert len(c) > 10_000 and c.normals_from == "faces"
    # Normals are the faces' outward normals: +z on top, -z below.
    top, bottom = c.points[:, 2] > 0.01 - 1e-6, c.points[:, 2] < 1e-6
    np.testing.assert_allclose(c.normals[top], np.tile([0, 0, 1.0], (top.sum(), 1)), atol=1e-6)
    np.testing.assert_allclose(c.normals[bottom], np.tile([0, 0, -1.0], (bottom.sum(), 1)), atol=1e-6)
    assert np.array_equal(load_cloud(p).points, c.points)  # deterministic
    slds = generate_slds(c.points, c.normals, params)
    assert len(slds) > 200
    flat = np.abs(slds.normals[:, 2]) > 0.99
    assert flat.mean() > 0.9
    assert (slds.normals[flat, 2] > 0).sum() > 20 and (slds.normals[flat, 2] < 0).sum() > 20  # both faces
    # The discs cover the plate, not only its corners.
    assert np.ptp(slds.centres[:, 0]) > 0.9 and np.ptp(slds.centres[:, 1]) > 0.9


def test_coarse_wavy_obj_mesh_gives_slds(tmp_path):
    xs, ys = np.meshgrid(np.arange(0.0, 2.01, 0.2), np.arange(0.0, 2.01, 0.2))
    verts = np.column_stack([xs.ravel(), ys.ravel(), 0.1 * np.sin(2.0 * xs.ravel())])
    n = xs.shape[1]
    tris = [(r * n + c, r * n + c + 1, (r + 1) * n + c + 1) for r in range(n - 1) for c in range(n - 1)]
    tris += [(r * n + c, (r + 1) * n + c + 1, (r + 1) * n + c) for r in range(n - 1) for c in range(n - 1)]
    p = tmp_path / "wavy.obj"
    p.write_text("".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in verts)
                 + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tris))
    c = load_cloud(p)
    assert len(c) > 20 * len(verts) and c.normals_from == "faces"
    assert (c.normals[:, 2] > 0).all()  # counter-clockwise seen from +z
    slds = generate_slds(c.points, c.normals, Params())
    assert len(slds) > 500 and (slds.normals[:, 2] > 0).all()
    assert slds.n_unregistered < 0.1 * len(c)


def test_dense_scan_mesh_keeps_its_vertices():
    from tests.test_cloud import PANEL

    c = load_cloud(PANEL, radius=0.04)
    assert len(c) == 29768 and c.normals_from == "faces"


def test_scale_multiplies_coordinates(tmp_path):
    pts = np.random.default_rng(0).uniform(0.0, 1000.0, (100, 3))
    p = tmp_path / "mm.xyz"
    np.savetxt(p, pts)
    np.testing.assert_allclose(load_cloud(p, scale=0.001).points, pts * 0.001, rtol=1e-15)
    with pytest.raises(CloudError, match=err(p, "scale and radius must be positive")):
        load_cloud(p, scale=0.0)


# --------------------------------------------------------------------------------- sparse hints


def plane_mm(step_mm: float = 5.0) -> np.ndarray:
    """A 1 m plate sampled every ``step_mm``, in millimetres."""
    xs, ys = np.meshgrid(np.arange(0.0, 1000.0, step_mm), np.arange(0.0, 1000.0, step_mm))
    return np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])


def test_hint_for_a_cloud_in_millimetres():
    pts, params = plane_mm(), Params()
    slds = generate_slds(pts, None, params)
    hint = sparse_result_hint(pts, params, slds)
    assert len(slds) == 0 and hint is not None
    assert "5 m apart" in hint and "--scale 0.001" in hint and "millimetres" in hint
    scaled = generate_slds(pts * 0.001, None, params)
    assert len(scaled) > 100 and sparse_result_hint(pts * 0.001, params, scaled) is None


def test_hint_for_points_sparse_for_the_radius():
    xs, ys = np.meshgrid(np.arange(0.0, 3.0, 0.05), np.arange(0.0, 3.0, 0.05))
    pts = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    params = Params()
    hint = sparse_result_hint(pts, params, generate_slds(pts, None, params))
    assert hint is not None and "0.05 m apart" in hint and "--radius" in hint and "--scale" not in hint


def test_hint_for_a_volume():
    blob = np.random.default_rng(1).uniform(0.0, 0.2, (20000, 3))
    hint = sparse_result_hint(blob, Params(), generate_slds(blob, None, Params()))
    assert hint is not None and "not planar" in hint


def test_no_hint_for_a_good_result(panel):
    params = Params()
    assert sparse_result_hint(panel.points, params, generate_slds(panel.points, panel.normals, params)) is None


def test_cli_prints_the_hint_and_applies_scale(tmp_path, capsys):
    from sldseg.app.cli import main

    p = tmp_path / "plate_mm.xyz"
    np.savetxt(p, plane_mm(10.0))
    assert main(["slds", str(p)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"SLDs\s+0\n", out) and "\nhint " in out and "--scale 0.001" in out
    assert main(["slds", str(p), "--scale", "0.001"]) == 0
    out = capsys.readouterr().out
    assert "\nhint" not in out and int(re.search(r"SLDs\s+(\d+)", out).group(1)) > 100


def test_hint_ignores_unrelated_fields():
    pts = np.random.default_rng(0).uniform(0, 1, (100, 3))
    fake = SimpleNamespace(n_unregistered=0, n_planarity_rejects=0, n_too_few_rejects=0)
    assert sparse_result_hint(pts, Params(), fake) is None
