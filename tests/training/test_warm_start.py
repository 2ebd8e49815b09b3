"""Stage 1 warm start: a new preset starts from a trained model's compatible networks."""

from __future__ import annotations

import torch

from pipeline.model.ganhead import GANHead
from pipeline.model.tiny_head import tiny_head_model
from pipeline.training.warm_start import warm_start


def test_compatible_networks_are_copied_and_codes_are_not():
    head = tiny_head_model()
    old = GANHead.from_preset("small", 3, head_model=head, seed=1)
    with torch.no_grad():
        for table in (old.z_shape, old.z_detail, old.z_color):
            table.weight.normal_()
    new = GANHead.from_preset("anchored", 5, head_model=head, seed=2)
    report = warm_start(new, old)
    assert report["adapted"] == ["color_net.mlp.layers.0.v"]
    for name in ("generator.const", "occupancy_net.mlp.layers.2.v", "deformer.bases_net.head.weight"):
        assert torch.equal(new.state_dict()[name], old.state_dict()[name]), name
    assert torch.count_nonzero(new.z_shape.weight) == 0 and torch.count_nonzero(new.z_color.weight) == 0
    # T's first layer: xyz/PE columns, then 16 texture-model columns at zero, then the old code's columns
    pe, k = new.preset.color.pe_dim, new.preset.uv_components
    v_new, v_old = new.color_net.mlp.layers[0].v, old.color_net.mlp.layers[0].v
    assert torch.equal(v_new[:, :pe], v_old[:, :pe]) and torch.count_nonzero(v_new[:, pe : pe + k]) == 0
    assert torch.equal(v_new[:, pe + k :], v_old[:, pe:])
    # the effective colour weights of the old columns are unchanged (the zero columns add no norm)
    w_new, w_old = new.color_net.mlp.layers[0].weight, old.color_net.mlp.layers[0].weight
    assert torch.allclose(w_new[:, pe + k :], w_old[:, pe:], atol=1e-6)
    assert new.part_net is not None and any("z_shape" in s for s in report["skipped"])


def test_shared_scans_start_from_their_own_codes():
    head = tiny_head_model()
    old = GANHead.from_preset("small", 3, head_model=head, seed=1)
    with torch.no_grad():
        for table in (old.z_shape, old.z_detail, old.z_color):
            table.weight.normal_()
    new = GANHead.from_preset("anchored", 2, head_model=head, seed=2)
    report = warm_start(new, old, ["b", "new"], ["a", "b", "c"])
    assert report["codes_matched"] == 1
    assert torch.equal(new.z_shape.weight[0], old.z_shape.weight[1])
    assert torch.allclose(new.z_shape.weight[1], old.z_shape.weight.mean(dim=0))
    k = new.preset.uv_components
    assert torch.equal(new.z_color.weight[0, k:], old.z_color.weight[1]) and not new.z_color.weight[:, :k].any()
