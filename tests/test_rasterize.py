"""Rasterizer backends: cpu kernel vs torch reference, torch vs finite differences and closed forms."""
from __future__ import annotations

import math
import sys
import types

import pytest
import torch

from mapping.pose import se3_exp
from mapping.rasterize import available_backends, rasterize, visible_rows

WIDTH, HEIGHT = 70, 45                       # not multiples of the tile size: partial tiles
INTRINSICS = (60.0, 62.0, 33.0, 24.0)
BACKGROUND = torch.tensor([0.2, 0.5, 0.9])


def random_rotation(g: torch.Generator, angle: float) -> torch.Tensor:
    axis = torch.nn.functional.normalize(torch.randn(3, generator=g), dim=0)
    k = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return torch.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def make_scene(seed: int, dtype=torch.float32):
    """Camera-frame groups mapped to world by a random pose: a dense overlapping cluster, sub-pixel
    Gaussians, off-screen ones (left/right/above), ones behind the camera and inside the near plane."""
    g = torch.Generator().manual_seed(seed)
    groups = []

    def add(n, centre, spread, scale_lo, scale_hi):
        pts = torch.tensor(centre) + spread * torch.randn(n, 3, generator=g) * torch.tensor([1.0, 1.0, 0.3])
        log_s = torch.empty(n, 3).uniform_(math.log(scale_lo), math.log(scale_hi), generator=g)
        groups.append((pts, torch.exp(log_s)))

    add(150, [0.0, 0.0, 3.0], 0.5, 0.03, 0.3)       # overlapping cluster
    add(40, [0.3, -0.2, 2.5], 0.6, 1e-4, 1e-3)      # tiny, sub-pixel
    add(20, [6.0, 0.0, 3.0], 0.5, 0.05, 0.3)        # off-screen right (some reach in)
    add(20, [-5.0, -4.0, 2.0], 0.5, 0.05, 0.3)      # off-screen top-left
    add(20, [0.0, 0.0, -2.0], 0.5, 0.05, 0.3)       # behind the camera
    add(10, [0.0, 0.0, 0.005], 0.01, 0.01, 0.02)    # between the camera and the near plane
    pts_cam = torch.cat([p for p, _ in groups])
    scales = torch.cat([s for _, s in groups])
    n = pts_cam.shape[0]
    rot = random_rotation(g, 0.3)
    trans = 0.2 * torch.randn(3, generator=g)
    viewmat = torch.eye(4)
    viewmat[:3, :3], viewmat[:3, 3] = rot, trans
    means = (pts_cam - trans) @ rot                  # world = R^T (p_cam - t)
    quats = torch.randn(n, 4, generator=g)
    opacities = 0.05 + 0.9 * torch.rand(n, generator=g)
    opacities[:15] = 0.995                           # alpha clamped at 0.99 near their centres
    colors = torch.rand(n, 3, generator=g)
    params = [x.to(dtype).requires_grad_(True) for x in (means, quats, scales, opacities, colors)]
    return params, viewmat.to(dtype)


def render_and_grads(backend, params, viewmat, seed=0, **kwargs):
    out = rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, backend=backend, near=0.05, **kwargs)
    g = torch.Generator().manual_seed(seed)
    loss = sum((getattr(out, name) * torch.randn(getattr(out, name).shape, generator=g).to(out.color)).sum()
               for name in ("color", "depth", "alpha"))
    return out, torch.autograd.grad(loss, params)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cpu_matches_torch_reference(seed, dtype):
    params, viewmat = make_scene(seed, dtype)
    ref, ref_grads = render_and_grads("torch", params, viewmat, background=BACKGROUND.to(dtype))
    out, grads = render_and_grads("cpu", params, viewmat, background=BACKGROUND.to(dtype))
    # Dense enough that pixels hit the 1e-4 transmittance stop, sparse enough to leave gaps.
    assert ref.alpha.max() > 0.9998 and (ref.alpha < 1e-3).any()
    for name in ("color", "depth", "alpha"):
        a, b = getattr(out, name), getattr(ref, name)
        assert a.dtype == dtype and a.shape == b.shape
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0, msg=f"{name} differs")
    torch.testing.assert_close(out.radii, ref.radii)
    for name, g, g_ref in zip(("means", "quats", "scales", "opacities", "colors"), grads, ref_grads):
        assert g_ref.abs().max() > 0, name
        err = (g - g_ref).abs().max() / g_ref.abs().max()
        assert err < 1e-4, f"{name} gradient relative error {err:.2e}"


def test_culled_gaussians_get_no_gradient_and_zero_radius():
    params, viewmat = make_scene(0)
    out, grads = render_and_grads("cpu", params, viewmat)
    behind = slice(250, 270)                     # the behind-camera group
    near_group = slice(270, 280)                 # between the camera and the near plane
    assert torch.all(out.radii[behind] == 0) and torch.all(out.radii[near_group] == 0)
    assert (out.radii[:150] > 0).float().mean() > 0.95
    culled = out.radii == 0
    for g in grads:
        assert torch.all(g[culled] == 0)


def test_rendering_only_the_visible_rows_gives_the_same_image_and_gradients():
    params, viewmat = make_scene(1)
    rows = visible_rows(params[0], params[2], viewmat, INTRINSICS, WIDTH, HEIGHT, 0.05, 1e10)
    assert 150 <= len(rows) < len(params[0]) - 30          # the behind-camera and near-plane groups are out
    full, full_grads = render_and_grads("cpu", params, viewmat)
    part, part_grads = render_and_grads("cpu", [p[rows] for p in params], viewmat)
    for name in ("color", "depth", "alpha"):
        torch.testing.assert_close(getattr(part, name), getattr(full, name), atol=1e-6, rtol=0)
    assert torch.equal(part.radii, full.radii[rows]) and not full.radii[torch.ones(len(full.radii), dtype=bool)
                                                                            .index_fill_(0, rows, False)].any()
    for g_part, g_full in zip(part_grads, full_grads):
        torch.testing.assert_close(g_part, g_full[rows], atol=1e-6, rtol=1e-5)


def few_gaussians(g: torch.Generator, n: int) -> list[torch.Tensor]:
    """float64 means, quats, scales, opacities (<= 0.8) and colours of n Gaussians 2-3 m in front of the camera:
    sparse enough that a finite-difference step crosses no threshold."""
    means = torch.cat([0.4 * torch.randn(n, 2, generator=g), 2.0 + torch.rand(n, 1, generator=g)], 1)
    params = [means, torch.randn(n, 4, generator=g), 0.1 + 0.2 * torch.rand(n, 3, generator=g),
              0.3 + 0.5 * torch.rand(n, generator=g), torch.rand(n, 3, generator=g)]
    return [p.double() for p in params]


def output_weights(g: torch.Generator, width: int, height: int) -> dict[str, torch.Tensor]:
    """Random float64 weights of the colour, depth and alpha outputs: a scalar loss that touches all three."""
    return {name: torch.randn(shape, generator=g, dtype=torch.float64)
            for name, shape in (("color", (3, height, width)), ("depth", (1, height, width)),
                                ("alpha", (1, height, width)))}


def test_torch_gradients_match_finite_differences():
    """float64, one tile, opacities <= 0.8 and few Gaussians: no threshold is crossed by the steps."""
    g = torch.Generator().manual_seed(3)
    width, height = 20, 16
    intrinsics = (18.0, 19.0, 10.2, 7.7)
    params = [p.requires_grad_(True) for p in few_gaussians(g, 6)]
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, 3] = torch.tensor([0.05, -0.1, 0.2])
    weights = output_weights(g, width, height)

    def loss(*ps):
        out = rasterize(*ps, viewmat, intrinsics, width, height, backend="torch", tile_size=32,
                        background=BACKGROUND.double())
        return sum((getattr(out, k) * w).sum() for k, w in weights.items())

    grads = torch.autograd.grad(loss(*params), params)
    eps = 1e-6
    for i, (name, p) in enumerate(zip(("means", "quats", "scales", "opacities", "colors"), params)):
        numeric = torch.zeros_like(p)
        flat = numeric.view(-1)
        for j in range(p.numel()):
            shifted = [q.detach().clone() for q in params]
            shifted[i].view(-1)[j] += eps
            up = loss(*shifted)
            shifted[i].view(-1)[j] -= 2 * eps
            flat[j] = (up - loss(*shifted)) / (2 * eps)
        torch.testing.assert_close(grads[i], numeric, rtol=1e-5, atol=1e-6 * numeric.abs().max().item(),
                                   msg=f"{name}: autograd vs finite differences")


@pytest.mark.parametrize("backend", ["cpu", "torch"])
def test_pose_gradients_match_finite_differences(backend):
    """The gradient of a render with respect to a twist correction of the camera (what the refinement's pose
    steps follow) against central differences of the twist; float64, one tile, no threshold crossed."""
    g = torch.Generator().manual_seed(5)
    width, height = 24, 18
    intrinsics = (20.0, 21.0, 12.3, 8.6)
    gaussians = few_gaussians(g, 8)
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = random_rotation(g, 0.1).double()
    viewmat[:3, 3] = torch.tensor([0.05, -0.1, 0.2])
    weights = output_weights(g, width, height)

    def loss(twist):
        out = rasterize(*gaussians, se3_exp(twist) @ viewmat, intrinsics, width, height, backend=backend,
                        tile_size=32, background=BACKGROUND.double())
        return sum((getattr(out, k) * w).sum() for k, w in weights.items())

    twist = torch.tensor([0.01, -0.02, 0.015, 0.03, -0.01, 0.02], dtype=torch.float64, requires_grad=True)
    (grad,) = torch.autograd.grad(loss(twist), [twist])
    eps = 1e-6
    numeric = torch.stack([(loss(twist.detach() + eps * e) - loss(twist.detach() - eps * e)) / (2 * eps)
                           for e in torch.eye(6, dtype=torch.float64)])
    assert numeric.abs().min() > 1e-3                      # every direction moves the render
    torch.testing.assert_close(grad, numeric, rtol=1e-5, atol=1e-6 * numeric.abs().max().item())


def camera_facing_scene(zs, opacities, colors, scale=0.05):
    """Isotropic Gaussians on the optical axis; cx, cy put the axis on the centre of pixel (10, 8)."""
    n = len(zs)
    means = torch.zeros(n, 3)
    means[:, 2] = torch.tensor(zs)
    return [means, torch.tensor([[1.0, 0, 0, 0]] * n), torch.full((n, 3), scale),
            torch.tensor(opacities), torch.tensor(colors)]


@pytest.mark.parametrize("backend", ["torch", "cpu"])
def test_single_gaussian_matches_closed_form(backend):
    f, z, s, o = 40.0, 2.0, 0.05, 0.7
    params = camera_facing_scene([z], [o], [[0.9, 0.4, 0.1]], scale=s)
    out = rasterize(*params, torch.eye(4), (f, f, 10.5, 8.5), 21, 17, backend=backend, background=BACKGROUND)
    variance = (f * s / z) ** 2 + 0.3                # EWA projection + 0.3 px dilation
    ys, xs = torch.meshgrid(torch.arange(17.0), torch.arange(21.0), indexing="ij")
    r2 = (xs + 0.5 - 10.5) ** 2 + (ys + 0.5 - 8.5) ** 2
    alpha = o * torch.exp(-0.5 * r2 / variance)
    alpha = torch.where(alpha >= 1 / 255, alpha, torch.zeros_like(alpha))
    torch.testing.assert_close(out.alpha[0], alpha, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.depth[0], z * alpha, atol=1e-5, rtol=0)
    expected = alpha * params[4][0][:, None, None] + (1 - alpha) * BACKGROUND[:, None, None]
    torch.testing.assert_close(out.color, expected, atol=1e-6, rtol=0)
    assert out.radii[0] == pytest.approx(3 * math.sqrt(variance), rel=1e-5)


@pytest.mark.parametrize("backend", ["torch", "cpu"])
def test_depth_order_and_permutation_invariance(backend):
    """Front-to-back compositing by camera depth, whatever the input order."""
    zs, ops = [4.0, 2.0], [0.6, 0.9]
    cols = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]
    def render(p):
        return rasterize(*p, torch.eye(4), (40.0, 40.0, 10.5, 8.5), 21, 17, backend=backend,
                         background=BACKGROUND)
    out = render(camera_facing_scene(zs, ops, cols))
    swapped = render(camera_facing_scene(zs[::-1], ops[::-1], cols[::-1]))
    centre = (slice(None), 8, 10)
    front, back = 0.9, 0.6                           # the mean sits on the pixel centre: alpha = opacity
    expected = front * torch.tensor(cols[1]) + (1 - front) * back * torch.tensor(cols[0]) \
        + (1 - front) * (1 - back) * BACKGROUND
    torch.testing.assert_close(out.color[centre], expected, atol=1e-6, rtol=0)
    assert out.depth[0, 8, 10].item() == pytest.approx(front * 2.0 + (1 - front) * back * 4.0, abs=1e-6)
    for name in ("color", "depth", "alpha"):
        torch.testing.assert_close(getattr(out, name), getattr(swapped, name), atol=0, rtol=0)


@pytest.mark.parametrize("backend", ["torch", "cpu"])
def test_compositing_stops_before_transmittance_falls_below_1e_4(backend):
    params = camera_facing_scene([2.0, 3.0, 4.0], [0.98, 0.98, 0.98],
                                 [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    out = rasterize(*params, torch.eye(4), (40.0, 40.0, 10.5, 8.5), 21, 17, backend=backend)
    # After two layers T = 4e-4; the third would leave 8e-6 < 1e-4, so it is not composited.
    assert out.alpha[0, 8, 10].item() == pytest.approx(1 - 0.02 ** 2, abs=1e-6)
    assert out.color[2, 8, 10].item() == 0.0
    assert out.color[1, 8, 10].item() == pytest.approx(0.02 * 0.98, abs=1e-6)


@pytest.mark.parametrize("backend", ["torch", "cpu"])
def test_near_plane_is_chosen_by_the_caller(backend):
    """A monocular map may live at any scale: a Gaussian at z = 0.05 renders with near = 0.01."""
    params = camera_facing_scene([0.05], [0.8], [[1.0, 1.0, 1.0]], scale=0.002)
    def render(**kw):
        return rasterize(*params, torch.eye(4), (40.0, 40.0, 10.5, 8.5), 21, 17,
                         backend=backend, **kw)
    assert render(near=0.01).alpha.max() == pytest.approx(0.8, abs=1e-6)
    assert render(near=0.1).alpha.max() == 0.0
    assert render(near=0.001, far=0.04).alpha.max() == 0.0


@pytest.mark.parametrize("backend", ["torch", "cpu"])
def test_background(backend):
    params, viewmat = make_scene(4)
    plain = rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, backend=backend, near=0.05)
    with_bg = rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, backend=backend, near=0.05,
                        background=BACKGROUND)
    torch.testing.assert_close(with_bg.color, plain.color + (1 - plain.alpha) * BACKGROUND[:, None, None],
                               atol=1e-6, rtol=0)
    torch.testing.assert_close(with_bg.depth, plain.depth, atol=0, rtol=0)
    empty = [p[:0] for p in params]
    nothing = rasterize(*empty, viewmat, INTRINSICS, WIDTH, HEIGHT, backend=backend, background=BACKGROUND)
    torch.testing.assert_close(nothing.color, BACKGROUND[:, None, None].expand(3, HEIGHT, WIDTH))
    assert nothing.depth.abs().max() == 0 and nothing.alpha.abs().max() == 0


def test_backend_selection_errors():
    params, viewmat = make_scene(0)
    assert {"torch", "cpu"} <= set(available_backends())
    with pytest.raises(ValueError, match="unknown backend"):
        rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, backend="opengl")
    with pytest.raises(ValueError, match="scales"):
        rasterize(params[0], params[1], params[2][:, :2], *params[3:], viewmat, INTRINSICS, WIDTH, HEIGHT)
    with pytest.raises(ValueError, match="near"):
        rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, near=0.0)
    if not torch.cuda.is_available():
        assert "gsplat" not in available_backends()
        with pytest.raises(RuntimeError, match=r"gsplat.*CUDA.*fgslam\[cuda\]"):
            rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, backend="gsplat")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="gsplat backend needs CUDA")
def test_gsplat_matches_torch_reference():
    """With CUDA present gsplat must be installed (the `cuda` extra) and agree with the reference.

    gsplat bins tiles with its own (slightly larger, opacity-aware) extent, so pixels at a footprint's
    edge may differ by a few 1/255: compare the bulk, not the maximum."""
    assert "gsplat" in available_backends(), "CUDA is available but gsplat is not installed"
    params, viewmat = make_scene(5)
    ref, ref_grads = render_and_grads("torch", params, viewmat, background=BACKGROUND)
    cuda_params = [p.detach().cuda().requires_grad_(True) for p in params]
    out, grads = render_and_grads("gsplat", cuda_params, viewmat.cuda(), background=BACKGROUND.cuda())
    for name in ("color", "depth", "alpha"):
        a, b = getattr(out, name).cpu(), getattr(ref, name)
        assert a.shape == b.shape, name
        diff = (a - b).abs() / b.abs().max().clamp(min=1.0)
        assert diff.mean() < 2e-3 and diff.quantile(0.99) < 2e-2, f"gsplat {name} differs from the reference"
    for name, g, g_ref in zip(("means", "quats", "scales", "opacities", "colors"), grads, ref_grads):
        err = (g.cpu() - g_ref).norm() / g_ref.norm()
        assert err < 0.1, f"gsplat {name} gradient relative error {err:.2e}"


def test_gsplat_wrapper_conversions(monkeypatch):
    """Runs everywhere: a stand-in with gsplat.rasterization's documented inputs and outputs
    ([C,H,W,4] RGB + accumulated depth, [C,H,W,1] alpha, meta["radii"] [C,N,2]) built on the torch
    reference, so that the wrapper's argument and layout handling is checked without a GPU."""
    from mapping.rasterize import gsplat_backend

    def fake_rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
                           near_plane, far_plane, eps2d, packed, tile_size, render_mode, rasterize_mode):
        assert viewmats.shape == (1, 4, 4) and Ks.shape == (1, 3, 3) and render_mode == "RGB+D"
        assert eps2d == 0.3 and rasterize_mode == "classic" and not packed
        k = Ks[0]
        out = rasterize(means, quats, scales, opacities, colors, viewmats[0],
                        (k[0, 0], k[1, 1], k[0, 2], k[1, 2]), width, height, backend="torch",
                        near=near_plane, far=far_plane, tile_size=tile_size)
        render = torch.cat([out.color, out.depth]).permute(1, 2, 0)[None]
        return render, out.alpha.permute(1, 2, 0)[None], {"radii": out.radii[None, :, None].expand(1, -1, 2)}

    monkeypatch.setitem(sys.modules, "gsplat", types.SimpleNamespace(rasterization=fake_rasterization))
    monkeypatch.setattr(gsplat_backend, "gsplat_unavailable_reason", lambda: None)
    params, viewmat = make_scene(6)
    ref = rasterize(*params, viewmat, INTRINSICS, WIDTH, HEIGHT, backend="torch", near=0.05,
                    background=BACKGROUND)
    color, depth, alpha, radii = gsplat_backend.rasterize_gsplat(
        *params, viewmat, INTRINSICS, WIDTH, HEIGHT, 0.05, 1e10, BACKGROUND, 16)
    torch.testing.assert_close(color, ref.color, atol=1e-6, rtol=0)
    torch.testing.assert_close(depth, ref.depth)
    torch.testing.assert_close(alpha, ref.alpha)
    torch.testing.assert_close(radii, ref.radii)
