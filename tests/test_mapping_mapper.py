"""The Mapper end to end on an analytically rendered textured plane: seeding only where the map
does not explain a view, deformation that keeps renders consistent, and PSNR gains from mapping."""
import numpy as np
import pytest
import torch
from conftest import mapper_config
from scipy.spatial.transform import Rotation

from mapping.losses import psnr
from mapping.mapper import Mapper

W, H = 64, 48
K = (56.0, 56.0, (W - 1) / 2, (H - 1) / 2)   # data convention: pixel centres at integers
PLANE_Z = 2.0
FAST = {"iters_per_keyframe": 30, "final_iters": 30}


def pose(tx=0.0, ty=0.0, yaw=0.0, pitch=0.0):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("yx", [yaw, pitch]).as_matrix()
    T[:3, 3] = [tx, ty, 0.0]
    return T


def texture(x, y):
    return np.stack([0.5 + 0.3 * np.sin(6 * x) * np.cos(4 * y), 0.5 + 0.3 * np.sin(5 * y + 1.0),
                     0.5 + 0.25 * np.cos(7 * x - 3 * y)], axis=-1)


def view(T):
    """Image (3, H, W) and camera-z depth (H, W) of the plane z = PLANE_Z seen from T_wc."""
    fx, fy, cx, cy = K
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=-1) @ T[:3, :3].T
    depth = (PLANE_Z - T[2, 3]) / rays[..., 2]
    points = T[:3, 3] + depth[..., None] * rays
    image = texture(points[..., 0], points[..., 1]).astype(np.float32)
    return torch.from_numpy(image).permute(2, 0, 1).contiguous(), torch.from_numpy(depth.astype(np.float32))


def project(T, points):
    T_cw = np.linalg.inv(T)
    p = points @ T_cw[:3, :3].T + T_cw[:3, 3]
    return np.stack([K[0] * p[:, 0] / p[:, 2] + K[2], K[1] * p[:, 1] / p[:, 2] + K[3]], axis=1)


def render_psnr(mapper, T, kf_id=None):
    image, _ = view(T)
    return psnr(mapper.render(T, K, W, H, kf_id=kf_id).color, image)


@pytest.fixture(scope="module")
def mapped():
    """A map of one keyframe, optimised (shared by the tests that only read or copy it)."""
    mapper = Mapper(mapper_config(FAST, backend="cpu", exposure=False))
    image, depth = view(pose())
    mapper.add_keyframe(0, image, depth, pose(), K)
    initial = render_psnr(mapper, pose())
    mapper.optimize()
    return mapper, initial


def test_optimisation_improves_the_keyframe_render(mapped):
    mapper, initial = mapped
    final = render_psnr(mapper, pose())
    assert final > initial + 3.0 and final > 27.0


def test_new_keyframe_seeds_only_the_newly_seen_strip(mapped):
    mapper, _ = mapped
    before = mapper.num_gaussians
    moved = pose(tx=0.5)                       # 14 px of the new view lie outside keyframe 0
    image, depth = view(moved)
    added = mapper_copy_add(mapper, moved, image, depth)
    assert added.num_gaussians > before
    new_points = added.model.params["means"][added.model.anchor == 1].detach().numpy()
    u0 = project(pose(), new_points)[:, 0]
    assert np.all(u0 > W - 1 - 6), "a new Gaussian was seeded where keyframe 0 already explains the view"


def test_new_keyframe_seeds_in_front_of_the_map(mapped):
    mapper, _ = mapped
    image, depth = view(pose())
    depth = depth.clone()
    depth[10:20, 20:40] = 1.0                  # an object appeared in front of the plane
    image = image.clone()
    image[:, 10:20, 20:40] = 0.9
    added = mapper_copy_add(mapper, pose(), image, depth)
    new_points = added.model.params["means"][added.model.anchor == 1].detach().numpy()
    uv = project(pose(), new_points)
    assert len(new_points) > 0
    assert np.all((uv[:, 0] > 19.5) & (uv[:, 0] < 40.5) & (uv[:, 1] > 9.5) & (uv[:, 1] < 20.5))
    assert np.allclose(new_points[:, 2], 1.0, atol=1e-5)


def clone(mapper):
    """A new mapper holding keyframe 0 and a copy of `mapper`'s map."""
    copy = Mapper(mapper.config)
    first = mapper.keyframes[0]
    copy.add_keyframe(0, first.image, view(first.T_wc)[1], first.T_wc, first.intrinsics)   # its depth is not kept
    params = {k: v.detach() for k, v in mapper.model.params.items()}
    copy._install(params, mapper.model.anchor, torch.full((len(mapper.model),), -1))
    return copy


def mapper_copy_add(mapper, T, image, depth):
    copy = clone(mapper)
    copy.add_keyframe(1, image, depth, T, K)
    return copy


@pytest.mark.parametrize("ratio", [1.0, 1.7])
def test_pose_update_moves_gaussians_with_their_keyframe(mapped, ratio):
    """Render from the moved camera after the update == render from the old camera before it
    (depth times the depth ratio)."""
    copy = clone(mapped[0])
    T_old = copy.keyframes[0].T_wc
    before = copy.render(T_old, K, W, H)
    T_new = pose(tx=0.3, ty=-0.2, yaw=0.4, pitch=-0.3)
    T_new[2, 3] = 0.7
    assert copy.update_keyframes({0: T_new}, {0: ratio}) == copy.num_gaussians
    after = copy.render(T_new, K, W, H)
    assert torch.allclose(after.color, before.color, atol=2e-4)
    assert torch.allclose(after.alpha, before.alpha, atol=2e-4)
    assert torch.allclose(after.depth, ratio * before.depth, rtol=1e-4, atol=1e-4)
    assert torch.allclose(copy.keyframes[0].view.depth, ratio * mapped[0].keyframes[0].view.depth)
    assert np.array_equal(copy.keyframes[0].T_wc, T_new)


def test_pose_update_leaves_other_keyframes_gaussians_alone(mapped):
    copy = mapper_copy_add(mapped[0], pose(tx=0.5), *view(pose(tx=0.5)))
    other = copy.model.anchor == 1
    untouched = copy.model.params["means"][other].detach().clone()
    moved = copy.update_keyframes({0: pose(tx=1.0)})
    assert moved == int((~other).sum()) and bool(other.any())
    assert torch.equal(copy.model.params["means"][other], untouched)


def test_two_keyframes_then_refinement_render_a_held_out_view():
    mapper = Mapper(mapper_config(FAST, backend="cpu", iters_per_keyframe=20, final_iters=20), seed=3)
    poses = [pose(), pose(tx=0.3, yaw=0.05)]
    for kf_id, T in enumerate(poses):
        mapper.add_keyframe(kf_id, *view(T), T, K)
        mapper.optimize()
    held_out = pose(tx=0.15, yaw=0.025)
    before = render_psnr(mapper, held_out)
    mapper.finalize()
    assert render_psnr(mapper, poses[0], kf_id=0) > 27.0
    assert render_psnr(mapper, poses[1], kf_id=1) > 27.0
    assert render_psnr(mapper, held_out) > max(25.0, before - 0.5)


def test_mapping_is_deterministic():
    runs = []
    for _ in range(2):
        mapper = Mapper(mapper_config(FAST, backend="cpu", iters_per_keyframe=5), seed=5)
        mapper.add_keyframe(0, *view(pose()), pose(), K)
        mapper.optimize()
        runs.append(mapper.model.params["means"].detach())
    assert torch.equal(runs[0], runs[1])


def test_bad_inputs_name_what_is_wrong():
    mapper = Mapper(mapper_config(backend="cpu"))
    image, depth = view(pose())
    with pytest.raises(ValueError, match="image must be \\(3, H, W\\)"):
        mapper.add_keyframe(0, image.permute(1, 2, 0), depth, pose(), K)
    with pytest.raises(ValueError, match="depth must be"):
        mapper.add_keyframe(0, image, depth[:-1], pose(), K)
    with pytest.raises(ValueError, match="no valid depth"):
        mapper.add_keyframe(0, image, torch.zeros_like(depth), pose(), K)
    mapper.add_keyframe(0, image, depth, pose(), K)
    with pytest.raises(KeyError, match="unknown keyframe ids \\[3\\]"):
        mapper.update_keyframes({3: pose()})


def test_downsampled_view_sees_the_plane_where_the_full_view_does():
    """The half-resolution intrinsics put each block's centre on the ray the block averages: the plane's
    depth at a block centre is the depth the block's four pixels average to (linear in pixels to first
    order), and the image is the block mean."""
    from mapping.mapper import Keyframe, downsampled_view

    T = pose(yaw=0.2, pitch=0.1)
    image, depth = view(T)
    depth[:2, :2] = 0.0                             # an invalid pixel block, and one with a hole
    depth[10, 10] = 0.0
    half = downsampled_view(Keyframe(0, image, depth, T, K), 2)
    assert half.size == (W // 2, H // 2)
    assert torch.allclose(half.image, image.reshape(3, H // 2, 2, W // 2, 2).mean(dim=(2, 4)))
    fx, fy, cx, cy = half.intrinsics
    u, v = np.meshgrid(np.arange(W // 2), np.arange(H // 2))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=-1) @ T[:3, :3].T
    expected = (PLANE_Z - T[2, 3]) / rays[..., 2]
    got = half.depth.numpy()
    assert got[0, 0] == 0.0                          # no valid pixel: stays invalid
    assert got[5, 5] == pytest.approx(np.mean([depth[10, 11], depth[11, 10], depth[11, 11]]), rel=1e-6)
    inside = np.ones_like(got, dtype=bool)
    inside[0, 0] = inside[5, 5] = False
    assert np.abs(got - expected)[inside].max() < 1e-3 * expected.max()


def test_mapping_at_half_resolution_renders_the_full_view():
    mapper = Mapper(mapper_config(FAST, backend="cpu", exposure=False, downsample=2), seed=1)
    image, depth = view(pose())
    mapper.add_keyframe(0, image, depth, pose(), K)
    before = render_psnr(mapper, pose())
    mapper.optimize()
    mapper.finalize()
    assert render_psnr(mapper, pose()) > max(before + 2.0, 25.0)


def test_a_keyframe_the_map_explains_gets_the_reduced_budget():
    """`explained_iters_fraction`: the same view twice; the second is explained, so it gets fewer steps."""
    mapper = Mapper(mapper_config(FAST, backend="cpu", exposure=False, iters_per_keyframe=20,
                                  explained_iters_fraction=0.25))
    image, depth = view(pose())
    mapper.add_keyframe(0, image, depth, pose(), K)
    assert mapper.last_novelty == 1.0
    before = mapper.steps
    mapper.optimize()
    assert mapper.steps - before == 20
    mapper.add_keyframe(1, image, depth, pose(), K)
    assert mapper.last_novelty < 0.05
    before = mapper.steps
    mapper.optimize()
    assert 5 <= mapper.steps - before <= 6


@pytest.mark.parametrize("fraction, full_steps", [(0.25, 5), (1.0, 20), (0.0, 0)])
def test_the_refinement_goes_coarse_to_fine(fraction, full_steps):
    """`final_full_resolution`: the last steps of the refinement fit the full images, the ones before them the
    optimisation resolution; both improve the full-resolution render."""
    mapper = Mapper(mapper_config(FAST, backend="cpu", exposure=False, downsample=2, final_full_resolution=fraction),
                    seed=1)
    image, depth = view(pose())
    mapper.add_keyframe(0, image, depth, pose(), K)
    before = render_psnr(mapper, pose())
    sizes = []
    rasterize = mapper._rasterize
    mapper._rasterize = lambda T, k, width, height: sizes.append((width, height)) or rasterize(T, k, width, height)
    mapper.finalize(iters=20)
    assert sizes == [(W // 2, H // 2)] * (20 - full_steps) + [(W, H)] * full_steps
    mapper._rasterize = rasterize
    assert render_psnr(mapper, pose()) > before + 2.0


def test_keyframe_keeps_only_what_its_steps_read():
    """The mapper keeps a view of the caller's image (no copy; 8-bit stays 8-bit) and, at downsample > 1,
    releases the full-resolution depth once it has seeded: memory per keyframe is what the later steps read."""
    image, depth = view(pose())
    for hwc in (image.permute(1, 2, 0).contiguous(), (image.permute(1, 2, 0) * 255 + 0.5).to(torch.uint8)):
        for downsample in (1, 2):
            mapper = Mapper(mapper_config(FAST, backend="cpu", exposure=False, downsample=downsample))
            mapper.add_keyframe(0, hwc.permute(2, 0, 1), depth, pose(), K)
            kf = mapper.keyframes[0]
            assert kf.stored_image.data_ptr() == hwc.data_ptr() and kf.stored_image.dtype == hwc.dtype
            assert kf.image.dtype == torch.float32
            assert torch.allclose(kf.image, image, atol=0.5 / 255 + 1e-6)
            assert (kf.depth is None) == (downsample > 1)
            assert kf.view.depth.shape == (H // downsample, W // downsample)
            mapper.optimize(4)
            assert np.isfinite(mapper.finalize(4))


def test_save_then_load_renders_identically(tmp_path):
    """A map of two keyframes with trained exposures and degree-1 SH: the loaded mapper renders every keyframe
    (its exposure applied) and a novel view bit for bit as the saved one."""
    mapper = Mapper(mapper_config(FAST, backend="cpu", sh_degree=1, iters_per_keyframe=10, lr_exposure=0.05), seed=2)
    for kf_id, T in enumerate([pose(), pose(tx=0.3, yaw=0.1)]):
        image, depth = view(T)
        mapper.add_keyframe(kf_id, image * (1.0 + 0.3 * kf_id), depth, T, K)   # keyframe 1 brighter
        mapper.optimize()
    identity = torch.cat([torch.eye(3), torch.zeros(3, 1)], dim=1)
    assert not torch.equal(mapper.exposures.params[1].detach(), identity)       # it was trained: saving it matters
    assert mapper.model.params["sh_rest"].detach().any()
    mapper.save(tmp_path / "g.ply", tmp_path / "state.npz")
    loaded = Mapper.load(tmp_path / "g.ply", tmp_path / "state.npz", mapper.config)
    assert loaded.num_gaussians == mapper.num_gaussians and loaded.model.sh_degree == 1
    assert sorted(loaded.exposures.params) == [0, 1] and not loaded.keyframes
    novel = pose(tx=0.15, ty=0.1, pitch=0.1)
    for T, kf_id in [(pose(), 0), (pose(tx=0.3, yaw=0.1), 1), (novel, None)]:
        before, after = mapper.render(T, K, W, H, kf_id=kf_id), loaded.render(T, K, W, H, kf_id=kf_id)
        for name in ("color", "depth", "alpha"):
            assert torch.equal(getattr(before, name), getattr(after, name)), (kf_id, name)


def test_load_keeps_the_sh_degree_of_a_map_whose_top_bands_are_zero(tmp_path):
    """A fresh degree-3 map holds only zeros above its DC term: the state, not the PLY, says its degree (the
    refinement trains those bands)."""
    mapper = Mapper(mapper_config(FAST, backend="cpu", sh_degree=3, exposure=False))
    image, depth = view(pose())
    mapper.add_keyframe(0, image, depth, pose(), K)
    mapper.save(tmp_path / "g.ply", tmp_path / "state.npz")
    loaded = Mapper.load(tmp_path / "g.ply", tmp_path / "state.npz", mapper.config)
    assert loaded.model.sh_degree == 3 and loaded.model.params["sh_rest"].shape == (mapper.num_gaussians, 15, 3)
    with pytest.raises(RuntimeError, match="Mapper.save: the map is empty"):
        Mapper(mapper_config()).save(tmp_path / "empty.ply", tmp_path / "empty.npz")
