"""PLY export/import in the standard 3DGS layout and the TSDF mesh export."""
import numpy as np
import open3d as o3d
import pytest
import torch
from plyfile import PlyData

from mapping.gaussians import PARAM_NAMES, GaussianModel
from mapping.ply import load_ply, save_ply
from mapping.tsdf import save_mesh, tsdf_mesh


def random_model(n, degree):
    g = torch.Generator().manual_seed(degree)
    model = GaussianModel(degree)
    rest = (degree + 1) ** 2 - 1
    model.replace({"means": torch.randn(n, 3, generator=g), "log_scales": torch.randn(n, 3, generator=g),
                   "quats": torch.randn(n, 4, generator=g), "opacity_logits": torch.randn(n, generator=g),
                   "sh_dc": torch.randn(n, 3, generator=g), "sh_rest": torch.randn(n, rest, 3, generator=g)},
                  torch.randint(0, 100, (n,), generator=g))
    return model


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_ply_round_trip_is_exact(tmp_path, degree):
    """Every map is written at degree 3 (zeros above its own bands) and read back at its own degree."""
    model = random_model(50, degree)
    path = save_ply(tmp_path / "gaussians.ply", model)
    assert sum(p.name.startswith("f_rest_") for p in PlyData.read(str(path))["vertex"].properties) == 45
    loaded = load_ply(path)
    assert loaded.sh_degree == degree
    for name in PARAM_NAMES:
        assert torch.equal(loaded.params[name], model.params[name].detach()), name
    assert torch.equal(loaded.anchor, model.anchor)                       # from the sidecar
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gaussians.anchor.npy", "gaussians.ply"]  # no temporary


@pytest.mark.parametrize("degree", [0, 3])
def test_ply_records_have_the_original_3dgs_fixed_size(tmp_path, degree):
    """Read as the original 3DGS viewer does: header (vertex count on its third line), then N records of
    exactly its float32 properties, whatever the map's own SH degree."""
    model = random_model(1500, degree)
    path = save_ply(tmp_path / "gaussians.ply", model)
    raw = path.read_bytes()
    assert raw.split(b"\n")[2] == b"element vertex 1500"
    body = raw[raw.index(b"end_header\n") + len(b"end_header\n"):]
    records = np.frombuffer(body, dtype="<f4").reshape(1500, 62)          # 3 + 3 + 48 SH + 1 + 3 + 4
    p = {k: v.detach().numpy() for k, v in model.params.items()}
    assert np.array_equal(records[7, 6:9], p["sh_dc"][7])
    assert records[:, 9:54].any() == (degree > 0)                          # degree 0: 45 zeros
    assert np.array_equal(records[1000, :3], p["means"][1000])
    assert np.array_equal(records[1000, 54], p["opacity_logits"][1000])
    assert np.array_equal(records[1000, 58:], p["quats"][1000])
    assert np.array_equal(records[-1, 55:58], p["log_scales"][-1])


def test_anchors_of_an_older_file_or_another_tools(tmp_path):
    model = random_model(5, 0)
    path = save_ply(tmp_path / "g.ply", model)
    (tmp_path / "g.anchor.npy").unlink()
    assert torch.equal(load_ply(path).anchor, torch.full((5,), -1))     # another tool's file: no anchors
    np.save(tmp_path / "g.anchor.npy", np.zeros(4, np.int32))
    with pytest.raises(ValueError, match="g.anchor.npy: 4 anchors for 5 Gaussians"):
        load_ply(path)


def test_ply_uses_the_standard_3dgs_property_names(tmp_path):
    model = random_model(7, 1)
    vertex = PlyData.read(str(save_ply(tmp_path / "g.ply", model)))["vertex"]
    names = [p.name for p in vertex.properties]
    expected = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                + [f"f_rest_{i}" for i in range(45)] + ["opacity", "scale_0", "scale_1", "scale_2"]
                + ["rot_0", "rot_1", "rot_2", "rot_3"])
    assert names == expected
    p = model.params
    assert np.array_equal(vertex["scale_1"], p["log_scales"][:, 1].detach().numpy())    # log-scales
    assert np.array_equal(vertex["opacity"], p["opacity_logits"].detach().numpy())      # logits
    assert np.array_equal(vertex["rot_0"], p["quats"][:, 0].detach().numpy())           # w first
    # f_rest is channel-major: all 15 coefficients of R, then G, then B (degree 1's 3, then 12 zeros)
    assert np.array_equal(vertex["f_rest_16"], p["sh_rest"][:, 1, 1].detach().numpy())
    assert np.array_equal(vertex["f_rest_32"], p["sh_rest"][:, 2, 2].detach().numpy())
    assert not any(vertex[f"f_rest_{15 * c + k}"].any() for c in range(3) for k in range(3, 15))


def test_save_ply_never_drops_coefficients(tmp_path):
    with pytest.raises(ValueError, match="sh_degree=1 would drop coefficients of a degree-3 map"):
        save_ply(tmp_path / "g.ply", random_model(3, 3), sh_degree=1)
    assert load_ply(save_ply(tmp_path / "g.ply", random_model(3, 1), sh_degree=1)).sh_degree == 1


def test_load_ply_rejects_a_non_gaussian_file(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_box()
    o3d.io.write_triangle_mesh(str(tmp_path / "box.ply"), mesh)
    with pytest.raises(ValueError, match="box.ply: missing vertex properties"):
        load_ply(tmp_path / "box.ply")


def test_tsdf_mesh_of_a_plane_lies_on_the_plane(tmp_path):
    width, height, intrinsics = 64, 48, (50.0, 50.0, 31.5, 23.5)
    views = []
    for tx in (0.0, 0.2, 0.4):
        T = np.eye(4)
        T[0, 3] = tx
        color = np.full((height, width, 3), 0.5, np.float32)
        views.append((color, np.full((height, width), 2.0, np.float32), T))
    mesh = tsdf_mesh(views, intrinsics, width, height, voxel_size=0.02)
    vertices = np.asarray(mesh.vertices)
    assert len(mesh.triangles) > 100
    assert np.abs(vertices[:, 2] - 2.0).max() < 0.02
    path = save_mesh(tmp_path / "mesh.ply", mesh)
    assert len(o3d.io.read_triangle_mesh(str(path)).triangles) == len(mesh.triangles)


def test_tsdf_mesh_skips_views_that_touch_no_voxel(tmp_path):
    width, height, intrinsics = 32, 24, (30.0, 30.0, 15.5, 11.5)
    color = np.zeros((height, width, 3), np.float32)
    flat = np.full((height, width), 1.0, np.float32)
    speck = np.zeros((height, width), np.float32)
    speck[3, 3] = 1000.0                       # one pixel beyond max_depth: open3d touches no block
    assert len(tsdf_mesh([(color, speck, np.eye(4))], intrinsics, width, height, 0.05).triangles) == 0
    both = tsdf_mesh([(color, flat, np.eye(4)), (color, speck, np.eye(4))], intrinsics, width, height, 0.05)
    alone = tsdf_mesh([(color, flat, np.eye(4))], intrinsics, width, height, 0.05)
    assert len(both.triangles) == len(alone.triangles) > 0


def test_load_ply_at_a_given_degree(tmp_path):
    """Zero bands read back at the degree asked for; a degree that would drop nonzero bands is refused."""
    path = save_ply(tmp_path / "g.ply", random_model(4, 1))
    padded = load_ply(path, sh_degree=3)
    assert padded.sh_degree == 3 and not padded.params["sh_rest"][:, 3:].any()
    assert torch.equal(padded.params["sh_rest"][:, :3], load_ply(path).params["sh_rest"])
    with pytest.raises(ValueError, match="g.ply: SH bands 0..3, nonzero up to band 1: cannot be read at degree 0"):
        load_ply(path, sh_degree=0)
