"""The inference forms of the networks (`pipeline.model.inference`) give the model's own answers.

The avatar's fields (`pipeline.build.fields.GanheadFields`) run on folded weights; these tests
compare every field with the `GANHead` methods it stands for, on an untrained ``anchored`` model
(template prior, part head, face-atlas colour: every path) with random weights where the
initialisation leaves zeros, and on every MLP of the ``small`` and ``paper`` presets.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.build.fields import GanheadFields
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import load_head_model
from pipeline.model.inference import FoldedMLP


@pytest.fixture(scope="module")
def head():
    return load_head_model()


@pytest.fixture(scope="module")
def anchored(head):
    model = GANHead.from_preset("anchored", 1, head_model=head, seed=3).eval()
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():  # the residual's last layer and the bases head start at zero: make them count
        for p in model.parameters():
            if p.abs().max() == 0:
                p.copy_(0.05 * torch.randn(p.shape, generator=gen))
    return model


@pytest.mark.parametrize("preset", ["small", "paper"])
def test_folded_mlps_equal_the_modules(head, preset):
    model = GANHead.from_preset(preset, 1, head_model=head, seed=1).eval()
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(500, 3, generator=gen) * 2 - 1
    for name, mlp in [
        ("G", model.occupancy_net.mlp),
        ("N", model.normal_net.mlp),
        ("T", model.color_net.mlp),
        ("C", model.bases_net.mlp),
        ("D", model.deshape_net.mlp),
    ]:
        conds = [torch.randn(1, c, generator=gen) for c in mlp.cond_dims]
        point = [torch.randn(500, c, generator=gen) for c in mlp.cond_dims]
        with torch.no_grad():
            for k in range(len(conds) + 1):  # the first k conditions per subject, the rest per point
                full = [conds[i].expand(500, -1) if i < k else point[i] for i in range(len(conds))]
                want = mlp(x, full)
                folded = FoldedMLP(mlp, [conds[i] if i < k else None for i in range(len(conds))])
                got = folded(x, point[k:])
                torch.testing.assert_close(got.out, want.out, rtol=1e-4, atol=1e-4, msg=f"{name} out, k={k}")
                torch.testing.assert_close(got.feature, want.feature, rtol=1e-4, atol=1e-4, msg=f"{name} feature")


def test_folded_mlp_refuses_the_wrong_number_of_conditions(head):
    model = GANHead.from_preset("small", 1, head_model=head, seed=1)
    with pytest.raises(ValueError, match="condition slots"):
        FoldedMLP(model.color_net.mlp, [None])
    folded = FoldedMLP(model.occupancy_net.mlp, [None])
    with pytest.raises(ValueError, match="per-point conditions"):
        folded(torch.zeros(4, 3))


def test_avatar_fields_equal_the_model_methods(anchored):
    model = anchored
    p = model.preset
    rng = np.random.default_rng(0)
    z_s, z_d, z_c = (rng.normal(size=n).astype(np.float32) for n in (p.dim_shape, p.dim_detail, p.dim_color))
    betas = rng.normal(size=100) * 0.5
    fields = GanheadFields(model, z_s, z_d, z_c, betas, chunk=300)  # several blocks per call
    verts = model.deformer.flame.v_template.detach().numpy()
    pts = (verts[rng.integers(0, len(verts), 1000)] + rng.normal(scale=0.05, size=(1000, 3))).astype(np.float32)
    x = torch.from_numpy(pts)[None]
    t = {k: torch.from_numpy(v)[None] for k, v in (("s", z_s), ("d", z_d), ("c", z_c))}
    beta = torch.from_numpy(betas.astype(np.float32))[None]
    with torch.no_grad():
        volume = model.feature_volume(t["s"])
        x_n = model.neutral(x, beta)
        occ = model.occupancy(x_n, volume)
        nrm = model.normal(x_n, t["d"], occ.feature)
        thetas = model.subject(beta).thetas
        rgb = (model.color(x_n, t["c"], thetas, occ.feature, nrm.feature) * 0.5 + 0.5).clamp(0, 1)
        bases = model.deformer.bases(x_n)
        gate = model.expression_gate(x_n, volume)
        parts = model.part_logits(occ.feature).argmax(dim=-1)

    np.testing.assert_allclose(fields.occupancy(pts), occ.logit[0].numpy(), rtol=1e-4, atol=1e-4)
    color, normal = fields.surface(pts)
    away = ~np.any([eye.contains(pts) for eye in fields.fields.eyeballs], axis=0)  # eyeballs are painted
    assert away.sum() > 900
    np.testing.assert_allclose(color[away], rgb[0].numpy()[away], atol=1e-4)
    np.testing.assert_allclose(normal[away], nrm.normal[0].numpy()[away], atol=1e-4)
    w, e, pose = fields.bases(pts)
    np.testing.assert_allclose(w, bases.weights[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(e, (bases.expr_dirs * gate[..., None, None])[0].numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(pose, bases.pose_dirs[0].numpy(), rtol=1e-4, atol=1e-5)
    got_parts = fields.parts(pts)
    assert (got_parts == parts[0].numpy()).mean() > 0.995  # argmax ties may flip by rounding


def test_fields_built_again_reuse_the_volume_until_the_weights_change(anchored):
    import copy

    model = copy.deepcopy(anchored)
    p = model.preset
    rng = np.random.default_rng(1)
    z_s, z_d, z_c = (rng.normal(size=n).astype(np.float32) for n in (p.dim_shape, p.dim_detail, p.dim_color))
    pts = (model.deformer.flame.v_template.detach().numpy()[:400] * 1.01).astype(np.float32)
    first = GanheadFields(model, z_s, z_d, z_c)
    again = GanheadFields(model, z_s, z_d, z_c)  # the next stage of the same avatar
    assert again.volume is first.volume
    np.testing.assert_array_equal(again.occupancy(pts), first.occupancy(pts))
    other = GanheadFields(model, -z_s, z_d, z_c)  # another avatar
    assert not torch.equal(other.volume, first.volume)
    with torch.no_grad():  # weights changed in place (a training step): the volume is computed anew
        for w in model.generator.parameters():
            w.mul_(1.5)
    changed = GanheadFields(model, z_s, z_d, z_c)
    with torch.no_grad():
        expected = model.feature_volume(torch.from_numpy(z_s)[None])
    torch.testing.assert_close(changed.volume, expected, rtol=0, atol=0)
    assert not torch.equal(changed.volume, first.volume)


def test_colour_at_points_the_part_labels_saw_reuses_their_g_pass_with_the_same_answer(anchored):
    p = anchored.preset
    rng = np.random.default_rng(2)
    z_s, z_d, z_c = (rng.normal(size=n).astype(np.float32) for n in (p.dim_shape, p.dim_detail, p.dim_color))
    verts = anchored.deformer.flame.v_template.detach().numpy()
    pts = (verts[rng.integers(0, len(verts), 900)] + rng.normal(scale=0.03, size=(900, 3))).astype(np.float32)
    alone = GanheadFields(anchored, z_s, z_d, z_c, chunk=256).surface(pts)
    fields = GanheadFields(anchored, z_s, z_d, z_c, chunk=256)
    fields.parts(pts[100:700])  # extraction labels the skin, then colours the composed surface
    after = fields.surface(pts)
    for a, b in zip(alone, after, strict=True):
        np.testing.assert_array_equal(a, b)


def test_network_bench_reports_the_share_of_the_matmul_rate():
    from pipeline.benchmarks.network import bench_network

    report = bench_network(points=4096, surface_points=1024, repeats=1)
    assert report["matmul_2048_gflops"] > 0
    for query in ("occupancy", "surface"):
        r = report[query]
        assert r["points_per_s"] > 0 and r["flops_per_point"] > 1000
        assert r["gflops"] == pytest.approx(r["points_per_s"] * r["flops_per_point"] / 1e9, rel=0.01)
    assert report["surface"]["flops_per_point"] > report["occupancy"]["flops_per_point"]
