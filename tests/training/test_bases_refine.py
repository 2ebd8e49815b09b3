"""C's refinement on canonical-space pseudo-GT: lowers its error, touches only C, is deterministic."""

from __future__ import annotations

import pytest
import torch

from pipeline.errors import UserError
from pipeline.model.ganhead import GANHead
from pipeline.training.bases_refine import BasesRefineConfig, CanonicalTargets, refine_bases
from pipeline.training.checkpoint import head_model_digest, load_checkpoint, model_from_checkpoint, save_checkpoint
from pipeline.training.toy_cache import tiny_preset

SMALL_STEPS = BasesRefineConfig(steps=25, shell_points=200, box_points=100, lr=3e-3, seed=1)


@pytest.fixture
def stage1_checkpoint(tmp_path, head):
    model = GANHead(tiny_preset(), 2, head)
    return save_checkpoint(
        tmp_path / "stage1" / "last.safetensors",
        model,
        head_model_sha256=head_model_digest(head),
        stage=1,
        step=7,
        scan_ids=["a", "b"],
    )


def test_refinement_lowers_the_pseudo_gt_error_and_changes_only_c(stage1_checkpoint, tmp_path, head):
    before = model_from_checkpoint(load_checkpoint(stage1_checkpoint), head)
    result = refine_bases(stage1_checkpoint, tmp_path / "refined", SMALL_STEPS, head_model=head, progress=False)
    ckpt = load_checkpoint(result.checkpoint)
    assert ckpt.stage == 1 and ckpt.step == 7 and ckpt.scan_ids == ["a", "b"]
    after = model_from_checkpoint(ckpt, head)

    targets = CanonicalTargets(before, head)
    probe = targets.draw(SMALL_STEPS, torch.Generator().manual_seed(123))  # points the run never drew
    with torch.no_grad():
        assert targets.error(after, *probe) < 0.7 * targets.error(before, *probe)
    s0, s1 = before.state_dict(), after.state_dict()
    changed = {k for k in s0 if not torch.equal(s0[k], s1[k])}
    assert changed and all(k.startswith("deformer.bases_net.") for k in changed)
    assert (tmp_path / "refined" / "losses.png").stat().st_size > 0


def test_refinement_is_deterministic_and_refuses_a_stage2_checkpoint(stage1_checkpoint, tmp_path, head):
    a = refine_bases(stage1_checkpoint, tmp_path / "a", SMALL_STEPS, head_model=head, progress=False)
    b = refine_bases(stage1_checkpoint, tmp_path / "b", SMALL_STEPS, head_model=head, progress=False)
    sa, sb = load_checkpoint(a.checkpoint).model_state, load_checkpoint(b.checkpoint).model_state
    assert all(torch.equal(sa[k], sb[k]) for k in sa)

    model = model_from_checkpoint(load_checkpoint(stage1_checkpoint), head)
    stage2 = save_checkpoint(tmp_path / "s2.safetensors", model, head_model_sha256=head_model_digest(head), stage=2)
    with pytest.raises(UserError, match="stage-2"):
        refine_bases(stage2, tmp_path / "c", SMALL_STEPS, head_model=head, progress=False)
    with pytest.raises(UserError, match="not found"):
        refine_bases(tmp_path / "missing.safetensors", tmp_path / "d", SMALL_STEPS, head_model=head, progress=False)
