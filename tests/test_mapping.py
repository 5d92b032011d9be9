"""Unit checks of the mapper's parts: SH, losses, quaternions, optimizer state surgery,
densification, config schema."""
import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from skimage.metrics import structural_similarity

from fgslam.config import ConfigError, load_config
from fgslam.settings import settings_from
from mapping.config import MapConfigError, MapperConfig
from mapping.densify import densify_and_prune, reset_opacity, view_space_gradient
from mapping.gaussians import GaussianModel
from mapping.losses import depth_loss, isotropic_loss, ssim
from mapping.optim import MapOptimizer
from mapping.quaternion import matrix_to_quat, quat_multiply, quat_to_matrix
from mapping.sh import rgb_to_dc, sh_basis, sh_to_rgb


def fibonacci_sphere(n):
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (3 - math.sqrt(5)) * i
    r = torch.sqrt(1 - z * z)
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1)


def random_model(n, degree=0, seed=0):
    g = torch.Generator().manual_seed(seed)
    model = GaussianModel(degree)
    rest = (degree + 1) ** 2 - 1
    params = {"means": torch.randn(n, 3, generator=g), "log_scales": torch.randn(n, 3, generator=g) - 2,
              "quats": torch.randn(n, 4, generator=g), "opacity_logits": torch.randn(n, generator=g),
              "sh_dc": torch.randn(n, 3, generator=g), "sh_rest": torch.randn(n, rest, 3, generator=g)}
    model.replace(params, torch.randint(0, 5, (n,), generator=g))
    return model


def test_sh_basis_is_orthonormal_on_the_sphere():
    directions = fibonacci_sphere(40000)
    basis = sh_basis(directions, 3)
    gram = basis.T @ basis * (4 * math.pi / len(directions))
    assert torch.allclose(gram, torch.eye(16, dtype=gram.dtype), atol=2e-3)


def test_dc_coefficient_reproduces_colour_from_every_direction():
    rgb = torch.rand(10, 3)
    coefficients = torch.cat([rgb_to_dc(rgb)[:, None], torch.zeros(10, 8, 3)], dim=1)
    assert torch.allclose(sh_to_rgb(coefficients, fibonacci_sphere(10).float()), rgb, atol=1e-6)


def test_ssim_matches_skimage():
    a = torch.rand(3, 30, 41, generator=torch.Generator().manual_seed(1))
    b = (a + 0.3 * torch.rand(3, 30, 41)).clamp(0, 1)
    expected = structural_similarity(a.permute(1, 2, 0).numpy(), b.permute(1, 2, 0).numpy(), channel_axis=2,
                                     gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                     data_range=1.0)
    assert float(ssim(a, b)) == pytest.approx(expected, abs=1e-5)
    assert float(ssim(a, a)) == pytest.approx(1.0, abs=1e-6)


def test_depth_loss_is_alpha_weighted_and_scale_free():
    alpha = torch.tensor([[0.2, 1.0, 0.7]])
    expected_depth = torch.tensor([[2.0, 3.0, 1.0]])
    proxy = torch.tensor([[1.0, 3.5, 0.0]])      # the last pixel has no proxy
    loss = depth_loss(expected_depth * alpha, alpha, proxy, scale=2.0)
    assert float(loss) == pytest.approx((0.2 * 1.0 + 1.0 * 0.5) / 2 / 2.0)
    scaled = depth_loss(7 * expected_depth * alpha, alpha, 7 * proxy, scale=14.0)
    assert float(scaled) == pytest.approx(float(loss))


def test_isotropic_loss_vanishes_only_for_spheres():
    spheres = torch.log(torch.tensor([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3]]))
    needle = torch.log(torch.tensor([[0.3, 0.0, 0.0]]).clamp_min(1e-6))
    assert float(isotropic_loss(spheres, 1.0)) == pytest.approx(0.0, abs=1e-7)
    assert float(isotropic_loss(needle, 1.0)) == pytest.approx((0.2 + 0.1 + 0.1) / 3, rel=1e-4)


def test_quaternion_helpers_agree_with_rotation_matrices():
    rotations = Rotation.random(5, random_state=3).as_matrix()
    q = torch.stack([matrix_to_quat(r) for r in rotations])
    assert torch.allclose(quat_to_matrix(q), torch.from_numpy(rotations), atol=1e-12)
    product = quat_to_matrix(quat_multiply(q[0], q[1]))
    assert torch.allclose(product, torch.from_numpy(rotations[0] @ rotations[1]), atol=1e-12)


def test_view_space_gradient_recovers_the_pixel_gradient():
    """For a loss that depends on a mean only through its pixel position, the recovered gradient
    equals dL/du exactly (times W/2, H/2)."""
    T_cw = np.eye(4)
    T_cw[:3, :3] = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    T_cw[:3, 3] = [0.1, 0.2, 0.5]
    viewmat = torch.from_numpy(T_cw)
    fx, fy, cx, cy, w, h = 80.0, 90.0, 40.0, 30.0, 80, 60
    means = torch.tensor([[0.2, -0.1, 2.0], [-0.3, 0.4, 3.0]], dtype=torch.float64, requires_grad=True)
    pixel_grad = torch.tensor([[0.3, -0.7], [1.1, 0.2]], dtype=torch.float64)
    p = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    uv = torch.stack([fx * p[:, 0] / p[:, 2] + cx, fy * p[:, 1] / p[:, 2] + cy], dim=-1)
    (uv * pixel_grad).sum().backward()
    got = view_space_gradient(means.grad, means.detach(), viewmat, (fx, fy, cx, cy), w, h)
    expected = torch.sqrt((pixel_grad[:, 0] * w / 2) ** 2 + (pixel_grad[:, 1] * h / 2) ** 2)
    assert torch.allclose(got, expected, rtol=1e-10)


def test_remap_carries_adam_state_by_row():
    model = random_model(5)
    optimizer = MapOptimizer(model, {name: 0.01 for name in model.params})
    sum(p.square().sum() for p in model.params.values()).backward()
    optimizer.step()
    old_state = optimizer.adam.state[model.params["means"]]["exp_avg"].clone()
    old_means = model.params["means"].detach().clone()
    source = torch.tensor([4, 0, -1])
    params = {k: v.detach()[source.clamp_min(0)] for k, v in model.params.items()}
    optimizer.remap(params, torch.tensor([1, 2, 3]), source)
    state = optimizer.adam.state[model.params["means"]]["exp_avg"]
    assert torch.equal(state[0], old_state[4]) and torch.equal(state[1], old_state[0])
    assert torch.count_nonzero(state[2]) == 0
    assert torch.equal(model.params["means"][:2], old_means[[4, 0]])
    assert model.params["means"] is optimizer.adam.param_groups[0]["params"][0]
    optimizer.zero_grad()
    model.params["means"].sum().backward()
    optimizer.step()                     # the optimizer still drives the new tensors


def test_densify_clones_small_splits_large_and_prunes():
    model = GaussianModel(0)
    logit = lambda o: math.log(o / (1 - o))  # noqa: E731
    params = {"means": torch.zeros(4, 3), "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(4, 1),
              "log_scales": torch.log(torch.tensor([0.01, 0.5, 0.01, 5.0]))[:, None].repeat(1, 3),
              "opacity_logits": torch.tensor([logit(0.5), logit(0.5), logit(0.001), logit(0.5)]),
              "sh_dc": torch.zeros(4, 3), "sh_rest": torch.zeros(4, 0, 3)}
    model.replace(params, torch.tensor([7, 8, 9, 10]))
    grad = torch.tensor([1.0, 1.0, 1.0, 1.0])   # all above the threshold
    new, anchor, source = densify_and_prune(model, grad, 0.5, split_size=0.1, prune_opacity=0.005,
                                            prune_size=2.0, generator=torch.Generator().manual_seed(0))
    # 0 kept + 1 clone, 1 replaced by two children at scale / 1.6, 2 (transparent) and 3 (huge) pruned
    assert anchor.tolist() == [7, 7, 8, 8]
    assert source.tolist() == [0, -1, -1, -1]
    assert torch.allclose(torch.exp(new["log_scales"][2:]), torch.full((2, 3), 0.5 / 1.6))
    assert not torch.equal(new["means"][2], new["means"][3])


def test_opacity_reset_caps_opacity():
    model = random_model(20)
    reset_opacity(model, 0.01)
    assert float(torch.sigmoid(model.params["opacity_logits"].detach()).max()) <= 0.01 + 1e-6


def test_base_config_section_is_the_mapper_schema():
    section = load_config(None)["mapping"]
    assert dataclasses.asdict(MapperConfig.from_dict(section)) == section
    assert settings_from(section, MapperConfig, "mapping") == MapperConfig.from_dict(section)
    with pytest.raises(MapConfigError, match="mapping: unknown key.*lr_mean"):
        MapperConfig.from_dict({**section, "lr_mean": 0.1})
    with pytest.raises(MapConfigError, match="mapping: missing key.*window"):
        MapperConfig.from_dict({k: v for k, v in section.items() if k != "window"})
    with pytest.raises(MapConfigError, match=r"mapping.sh_degree=4: must be in \[0, 3\]"):
        MapperConfig.from_dict({**section, "sh_degree": 4})
    with pytest.raises(ConfigError, match="mapping.window='5': expected an integer"):
        settings_from({**section, "window": "5"}, MapperConfig, "mapping")
    with pytest.raises(ConfigError, match=r"mapping.sh_degree=4: must be in \[0, 3\]"):    # mapping's own check
        settings_from({**section, "sh_degree": 4}, MapperConfig, "mapping")
