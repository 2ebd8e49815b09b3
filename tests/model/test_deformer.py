"""The deformer: forward map vs FLAME, canonical identity, Broyden round trip, root choice, implicit gradient."""

from __future__ import annotations

import dataclasses
import os

import pytest
import torch
from torch import nn

from pipeline.model.broyden import broyden
from pipeline.model.deformer import VAL_PAD, Deformer, ModelFrame, select_max_occupancy
from pipeline.model.flame import CANONICAL_JAW
from pipeline.model.networks import Bases
from pipeline.model.presets import SMALL, Preset
from pipeline.testing.tiny_head import tiny_head_model


@pytest.fixture
def device() -> torch.device:
    return torch.device(os.environ.get("GANHEAD_TEST_DEVICE", "cpu"))


def _deformer(
    device: torch.device, dtype: torch.dtype = torch.float32, gain: float = 2.0, seed: int = 0, preset: Preset = SMALL
) -> Deformer:
    """A small-preset deformer whose C varies in space (gain on every layer) with non-zero P, E."""
    torch.manual_seed(seed)
    deformer = Deformer(tiny_head_model(), preset)
    with torch.no_grad():
        deformer.bases_net.head.weight.normal_(0.0, 0.01)
        deformer.bases_net.head.bias.normal_(0.0, 0.01)
        for layer in deformer.bases_net.mlp.layers:
            layer.g.mul_(gain)
    return deformer.to(device=device, dtype=dtype)


def _random_subject(deformer: Deformer, batch: int, seed: int, pose_scale: float = 0.3):
    gen = torch.Generator().manual_seed(seed)
    ref = deformer.flame.v_template
    betas = torch.randn(batch, 100, generator=gen)
    pose = torch.zeros(batch, 15)
    pose[:, :9] = (torch.rand(batch, 9, generator=gen) * 2 - 1) * pose_scale  # root, neck, jaw
    pose[:, 6] += CANONICAL_JAW
    expression = 0.5 * torch.randn(batch, 50, generator=gen)
    return [t.to(device=ref.device, dtype=ref.dtype) for t in (betas, expression, pose)]


def _random_points(deformer: Deformer, batch: int, n: int, seed: int) -> torch.Tensor:
    """Points in the canonical head's bounding box (model frame)."""
    gen = torch.Generator().manual_seed(seed)
    ref = deformer.flame.v_template
    lo, hi = ref.min(dim=0).values.cpu(), ref.max(dim=0).values.cpu()
    pts = lo + (hi - lo) * torch.rand(batch, n, 3, generator=gen, dtype=torch.float64)
    return pts.to(device=ref.device, dtype=ref.dtype)


class LookupBases(nn.Module):
    """A stand-in C returning FLAME's own W, P, E of the nearest canonical vertex."""

    def __init__(self, points: torch.Tensor, weights: torch.Tensor, pose_dirs: torch.Tensor, expr_dirs: torch.Tensor):
        super().__init__()
        self.points, self.weights, self.pose_dirs, self.expr_dirs = points, weights, pose_dirs, expr_dirs

    def forward(self, x_n: torch.Tensor) -> Bases:
        lead = x_n.shape[:-1]
        idx = torch.cdist(x_n.reshape(-1, 3), self.points).argmin(dim=1)
        return Bases(
            self.weights[idx].reshape(*lead, 5),
            self.pose_dirs[idx].reshape(*lead, 36, 3),
            self.expr_dirs[idx].reshape(*lead, 3, 50),
        )


def test_model_frame_scales_by_six_about_the_template_centre():
    model = tiny_head_model()
    frame = ModelFrame.for_head_model(model)
    assert frame.scale == 6.0
    centred = frame.to_model(model.v_template)
    assert abs(float(centred.max(axis=0).sum() + centred.min(axis=0).sum())) < 1e-5
    back = frame.to_metres(torch.from_numpy(centred))
    assert torch.allclose(back, torch.from_numpy(model.v_template), atol=1e-6)


def test_forward_map_with_flame_bases_reproduces_flame(device):
    """With C = FLAME's own W, P, E and D = 0, deforming canonical vertices gives FLAME's posed ones."""
    deformer = Deformer(tiny_head_model(), SMALL).to(device=device, dtype=torch.float64)
    flame = deformer.flame
    betas, expression, pose = _random_subject(deformer, 1, seed=1)
    canonical = flame(betas, torch.zeros_like(expression), deformer.subject(betas).pose).vertices
    posed = flame(betas, expression, pose).vertices
    n_v = flame.n_vertices
    deformer.bases_net = LookupBases(
        canonical[0],
        flame.weights,
        flame.posedirs.reshape(36, n_v, 3).transpose(0, 1),
        flame.shapedirs[:, :, 100:150],
    )
    with torch.no_grad():
        deformer.deshape_net.mlp.layers[-1].g.zero_()
        deformer.deshape_net.mlp.layers[-1].bias.zero_()
        out = deformer.deform(canonical, deformer.subject(betas, expression, pose))
    assert (out - posed).abs().max().item() < 1e-9


def test_canonical_pose_is_the_identity(device):
    """Jaw open 0.2 rad, ψ = 0: the deformation is the identity for any β, and so are the roots."""
    deformer = _deformer(device)
    betas, _, _ = _random_subject(deformer, 2, seed=2)
    subject = deformer.subject(betas)
    assert torch.all(subject.pose[:, 6] == CANONICAL_JAW)
    assert torch.count_nonzero(subject.pose[:, [i for i in range(15) if i != 6]]) == 0
    x_c = _random_points(deformer, 2, 64, seed=3)
    with torch.no_grad():
        x_d = deformer.deform(x_c, subject)
        roots = deformer.find_roots(x_d, subject)
    assert (x_d - x_c).abs().max().item() < 1e-5
    assert roots.converged.all()
    assert (roots.x_c - x_c[:, :, None]).norm(dim=-1).max().item() < 1e-4


def test_root_finding_round_trip(device):
    """Forward-deform random points under random β, θ, ψ; Broyden returns them (< 1e-4) for ≥ 99 % of converged."""
    deformer = _deformer(device)
    betas, expression, pose = _random_subject(deformer, 2, seed=4)
    subject = deformer.subject(betas, expression, pose)
    x_c = _random_points(deformer, 2, 300, seed=5)
    with torch.no_grad():
        x_d = deformer.deform(x_c, subject)
        roots = deformer.find_roots(x_d, subject)
    # Precondition: the deformation moves points and does not fold here, so the root is unique.
    assert (x_d - x_c).norm(dim=-1).mean().item() > 0.05
    assert torch.linalg.det(deformer.jacobian(x_c, subject)).min().item() > 0.0
    error = (roots.x_c - x_c[:, :, None]).norm(dim=-1)
    converged = roots.converged
    assert roots.residual_norm[converged].max().item() < SMALL.roots.cvg_thresh
    assert converged.any(dim=-1).float().mean().item() >= 0.99  # nearly every point has a root
    assert (error[converged] < 1e-4).float().mean().item() >= 0.99


def test_exact_initial_jacobian_also_round_trips(device):
    deformer = _deformer(device)
    betas, expression, pose = _random_subject(deformer, 1, seed=6)
    subject = deformer.subject(betas, expression, pose)
    x_c = _random_points(deformer, 1, 100, seed=7)
    with torch.no_grad():
        roots = deformer.find_roots(deformer.deform(x_c, subject), subject, exact_init_jacobian=True)
    error = (roots.x_c - x_c[:, :, None]).norm(dim=-1)
    assert (error[roots.converged] < 1e-4).float().mean().item() >= 0.99


def test_a_warm_root_under_slightly_changed_parameters_converges_in_a_few_steps(device):
    """The fit's warm start: roots found for one pose, with J⁻¹ there, refine to the roots of a nearby pose."""
    deformer = _deformer(device)
    betas, expression, pose = _random_subject(deformer, 1, seed=8)
    x_c = _random_points(deformer, 1, 200, seed=9)
    near = deformer.subject(betas, expression + 0.01, pose + 0.005)
    with torch.no_grad():
        x_d = deformer.deform(x_c, near)
    start = deformer.subject(betas, expression, pose)
    jac_inv = torch.linalg.inv(deformer.jacobian(x_c, start)[0])
    roots, converged = deformer.refine_roots(x_d, near, x_c[0], jac_inv, max_steps=5)
    assert roots.shape == x_c.shape and converged.shape == (1, 200)
    assert converged.float().mean().item() >= 0.99
    assert (roots - x_c)[converged].norm(dim=-1).max().item() < 1e-4


def test_initial_guesses_are_bone_wise_inverse_skinning(device):
    """Guess i is exact for a point rigidly attached to bone i (one-hot weight)."""
    deformer = _deformer(device)
    betas, expression, pose = _random_subject(deformer, 1, seed=8)
    subject = deformer.subject(betas, expression, pose)
    x_c = _random_points(deformer, 1, 10, seed=9)
    guesses = deformer.initial_guesses(x_c, subject)
    assert guesses.shape == (1, 10, 5, 3)
    for bone in range(5):
        a_c, a = subject.canonical_transforms[0, bone], subject.transforms[0, bone]
        x_d_bone = (a[:3, :3] @ torch.linalg.inv(a_c[:3, :3]) @ (x_c[0] - a_c[:3, 3]).T).T + a[:3, 3]
        again = deformer.initial_guesses(x_d_bone[None], subject)[0, :, bone]
        assert torch.allclose(again, x_c[0], atol=1e-5)


def test_select_max_occupancy_picks_the_best_converged_candidate():
    x_c = torch.arange(2 * 3 * 5 * 3, dtype=torch.float32).reshape(2, 3, 5, 3)
    logits = torch.tensor([[[0.1, 0.9, 0.5, -2.0, 3.0]] * 3] * 2)
    converged = torch.ones(2, 3, 5, dtype=torch.bool)
    converged[:, :, 4] = False  # the highest logit never converged: it must not win
    converged[1, 2] = False  # no root at all
    choice = select_max_occupancy(x_c, converged, logits)
    assert torch.equal(choice.index[0], torch.tensor([1, 1, 1]))
    assert torch.equal(choice.x_c[0, 0], x_c[0, 0, 1])
    assert choice.valid[0].all() and choice.valid[1, :2].all() and not choice.valid[1, 2]
    assert choice.logit[1, 2].item() == VAL_PAD
    assert torch.allclose(choice.logit[0], torch.full((3,), 0.9))


def test_choose_roots_uses_occupancy_at_neutral_candidates(device):
    """Through the deformer: the kept candidate is the converged one of highest occupancy at D(x_c)."""
    # folds, several distinct roots per point: a PE-free C with a gain of 4 on every layer makes them
    preset = dataclasses.replace(SMALL, bases=dataclasses.replace(SMALL.bases, multires=0))
    deformer = _deformer(device, gain=4.0, preset=preset)
    betas, expression, pose = _random_subject(deformer, 1, seed=10, pose_scale=0.5)
    subject = deformer.subject(betas, expression, pose)
    x_c = _random_points(deformer, 1, 60, seed=11)

    def occupancy(x_n: torch.Tensor) -> torch.Tensor:
        return -x_n[..., 1]  # prefers low neutral points

    with torch.no_grad():
        candidates = deformer.find_roots(deformer.deform(x_c, subject), subject)
        choice = deformer.choose_roots(candidates, subject, occupancy)
        neutral = deformer.neutral(candidates.x_c.reshape(1, -1, 3), betas).reshape(1, 60, 5, 3)
    expected = torch.where(candidates.converged, -neutral[..., 1], torch.full_like(neutral[..., 1], VAL_PAD))
    valid = candidates.converged.any(dim=-1)
    assert torch.equal(choice.valid, valid)
    assert torch.equal(choice.index[valid], expected.argmax(dim=-1)[valid])
    other = ((candidates.x_c - choice.x_c[:, :, None]).norm(dim=-1) > 1e-3) & candidates.converged
    assert other.any()  # the test exercises real alternative roots


def _solve_near(deformer: Deformer, x_d, subject, reference) -> torch.Tensor:
    roots = deformer.find_roots(x_d, subject, max_steps=200, cvg_thresh=1e-13)
    distance = (roots.x_c - reference[:, :, None]).norm(dim=-1)
    distance = torch.where(roots.converged, distance, torch.full_like(distance, float("inf")))
    best = distance.argmin(dim=-1)
    assert torch.isfinite(distance.min(dim=-1).values).all()
    return torch.gather(roots.x_c, 2, best[:, :, None, None].expand(-1, -1, 1, 3))[:, :, 0]


def test_implicit_gradient_matches_finite_differences(device):
    """d(w·x_c)/dφ through the root equals central differences for β, θ, ψ, x_d and weights of D and C."""
    deformer = _deformer(device, dtype=torch.float64)
    betas, expression, pose = _random_subject(deformer, 1, seed=12)
    x_true = _random_points(deformer, 1, 6, seed=13)
    with torch.no_grad():
        x_d = deformer.deform(x_true, deformer.subject(betas, expression, pose))
    weight = torch.randn(1, 6, 3, generator=torch.Generator().manual_seed(14), dtype=torch.float64).to(device)
    inputs = {"betas": betas, "expression": expression, "pose": pose, "x_d": x_d}
    leaves = {k: v.clone().requires_grad_(True) for k, v in inputs.items()}
    params = {
        "D.last.bias": deformer.deshape_net.mlp.layers[-1].bias,
        "D.first.v": deformer.deshape_net.mlp.layers[0].v,
        "C.head.weight": deformer.bases_net.head.weight,
        "C.mid.v": deformer.bases_net.mlp.layers[1].v,
        "C.last.g": deformer.bases_net.mlp.layers[-1].g,
    }
    subject = deformer.subject(leaves["betas"], leaves["expression"], leaves["pose"])
    with torch.no_grad():
        root = _solve_near(deformer, x_d, subject, x_true)
    x_c = deformer.implicit_correction(root, leaves["x_d"], subject)
    assert torch.equal(x_c.detach(), root)  # the correction leaves the value unchanged
    grads = torch.autograd.grad((weight * x_c).sum(), list(leaves.values()) + list(params.values()))
    analytic = dict(zip(list(leaves) + list(params), grads, strict=True))

    def loss(values: dict[str, torch.Tensor]) -> float:
        with torch.no_grad():
            sub = deformer.subject(values["betas"], values["expression"], values["pose"])
            return float((weight * _solve_near(deformer, values["x_d"], sub, x_true)).sum())

    checks = [("betas", (0, 0)), ("betas", (0, 7)), ("expression", (0, 3)), ("pose", (0, 6)), ("pose", (0, 4))]
    checks += [("x_d", (0, 2, 1)), ("D.last.bias", (1,)), ("D.first.v", (3, 5)), ("C.head.weight", (120, 7))]
    checks += [("C.head.weight", (10, 30)), ("C.mid.v", (2, 11)), ("C.last.g", (3,))]
    h = 1e-4
    worst = 0.0
    for name, idx in checks:
        target = inputs[name] if name in inputs else params[name]
        with torch.no_grad():
            original = target[idx].item()
            values = dict(inputs)
            target[idx] = original + h
            plus = loss(values)
            target[idx] = original - h
            minus = loss(values)
            target[idx] = original
        numeric = (plus - minus) / (2 * h)
        value = float(analytic[name][idx])
        assert abs(numeric) > 1e-6, f"{name}{idx}: gradient too small to test"
        worst = max(worst, abs(value - numeric) / abs(numeric))
    assert worst < 1e-4, f"worst relative error {worst:.2e}"  # measured ≈ 7e-6


def test_implicit_correction_reaches_bases_and_deshape_parameters(device):
    deformer = _deformer(device)
    betas, expression, pose = _random_subject(deformer, 1, seed=15)
    subject = deformer.subject(betas, expression, pose)
    x_d = deformer.deform(_random_points(deformer, 1, 32, seed=16), subject).detach()
    corr = deformer.correspondences(x_d, subject, lambda x_n: -x_n.norm(dim=-1), implicit_grad=True)
    corr.x_c[corr.valid].sum().backward()
    for net in (deformer.deshape_net, deformer.bases_net):
        assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
        assert any(p.grad.abs().sum() > 0 for p in net.parameters())


def test_broyden_solves_independent_problems_and_freezes_divergent_ones():
    """g_m(x) = A_m x + 0.1 sin(x) − b_m; problem 7 starts with a J⁻¹ that overshoots past dvg_thresh."""
    gen = torch.Generator().manual_seed(17)
    a = torch.eye(3) + 0.2 * torch.randn(8, 3, 3, generator=gen, dtype=torch.float64)
    b = 0.5 * torch.randn(8, 3, generator=gen, dtype=torch.float64)
    calls = torch.zeros(8, dtype=torch.int64)

    def residual(x: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        calls[ids] += 1
        return torch.bmm(a[ids], x[:, :, None])[:, :, 0] + 0.1 * torch.sin(x) - b[ids]

    x0 = torch.zeros(8, 3, dtype=torch.float64)
    jac_inv = torch.linalg.inv(a)
    jac_inv[7] *= 50.0
    result = broyden(residual, x0, jac_inv, max_steps=50, cvg_thresh=1e-10, dvg_thresh=1.0)
    assert result.converged[:7].all()
    assert residual(result.x[:7], torch.arange(7)).norm(dim=-1).max() < 1e-10
    assert not result.converged[7]
    assert calls[7].item() == 2  # the initial residual and one step, then frozen
    assert torch.equal(result.x[7], x0[7])  # the best iterate is kept, not the divergent one
    assert result.residual_norm[7].item() == pytest.approx(b[7].norm().item())


def test_root_finding_is_deterministic(device):
    results = []
    for _ in range(2):
        deformer = _deformer(device, seed=3)
        betas, expression, pose = _random_subject(deformer, 1, seed=18)
        subject = deformer.subject(betas, expression, pose)
        x_d = deformer.deform(_random_points(deformer, 1, 50, seed=19), subject).detach()
        results.append(deformer.find_roots(x_d, subject).x_c)
    assert torch.equal(results[0], results[1])


def test_normals_follow_a_global_rotation_and_stay_in_the_canonical_pose(device):
    deformer = _deformer(device)
    betas, _, _ = _random_subject(deformer, 1, seed=20)
    x_c = _random_points(deformer, 1, 16, seed=21)
    normals = torch.nn.functional.normalize(torch.randn(1, 16, 3, generator=torch.Generator().manual_seed(22)), dim=-1)
    normals = normals.to(x_c)
    weights = deformer.bases(deformer.neutral(x_c, betas)).weights
    same = deformer.deform_normals(normals, weights, deformer.subject(betas))
    assert torch.allclose(same, normals, atol=1e-5)  # the canonical jaw rotation is undone
    pose = deformer.subject(betas).pose.clone()
    pose[0, :3] = torch.tensor([0.3, -0.5, 0.2])  # root only: every bone turns by R_root
    rotated = deformer.deform_normals(normals, weights, deformer.subject(betas, pose=pose))
    r_root = deformer.subject(betas, pose=pose).transforms[0, 0, :3, :3]
    assert torch.allclose(rotated[0], normals[0] @ r_root.T, atol=1e-5)
