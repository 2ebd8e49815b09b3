"""Training: the loss goes down, kill-and-resume continues exactly, the cache reader's contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.errors import UserError
from pipeline.training.checkpoint import load_checkpoint, model_from_checkpoint
from pipeline.training.curves import read_csv
from pipeline.training.dataset import TrainingCache
from pipeline.training.losses import pseudo_ground_truth, stage1_losses, stage2_losses
from pipeline.training.toy_cache import TINY_SAMPLING, tiny_preset
from pipeline.training.trainer import TrainConfig, train


class Killed(Exception):
    """Stands in for the process dying between two checkpoints."""


def _config(stage: int, steps: int, **kw) -> TrainConfig:
    base = {"batch_size": 2, "checkpoint_every": 2, "sampling": TINY_SAMPLING, "seed": 3}
    base.update(kw)
    return TrainConfig(stage=stage, steps=steps, **base)


def _state(path):
    ckpt = load_checkpoint(path)
    tensors = dict(ckpt.model_state)
    for index, entries in ckpt.optimizer_state.items():
        tensors.update({f"optim/{index}/{k}": v for k, v in entries.items()})
    return ckpt.step, tensors


def _max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) if a[k].numel() else 0.0 for k in a)


def test_cache_batches_are_deterministic_and_in_the_model_frame(toy_cache, head):
    from pipeline.model.ganhead import GANHead

    model = GANHead(tiny_preset(), 2, head)
    cache = TrainingCache(toy_cache, model.frame, TINY_SAMPLING)
    a, b = cache.stage1_batch(5, 2, seed=1), cache.stage1_batch(5, 2, seed=1)
    assert torch.equal(a.points, b.points) and torch.equal(a.index, b.index)
    assert not torch.equal(a.points, cache.stage1_batch(6, 2, seed=1).points)
    assert a.points.shape == (2, 180, 3) and a.labels.shape == (2, 180)
    assert not a.lbs_mask[:, 160:].any()  # uniform points have no pseudo-GT
    # every scan appears items_per_scan times per epoch
    per_epoch = cache.steps_per_epoch(2)
    rows = np.concatenate([cache.rows(1, s, 2, seed=1) for s in range(per_epoch)])
    assert np.bincount(rows).tolist() == [10, 10]
    # points are model-frame (×6 about the template centre): the head spans about ±1
    assert 0.3 < float(a.points[:, :160].abs().max()) < 2.5
    # the pseudo-GT looked up by vertex equals the cache's own tables (×6 for P and E)
    with np.load(toy_cache / f"{cache.ids[0]}.npz") as npz:
        rows_ = npz["near_lbs"][:50]
        vertex = torch.from_numpy(npz["lbs_vertex"][rows_].astype(np.int64))
        w, p, e = pseudo_ground_truth(model, vertex)
        assert np.allclose(w.numpy(), npz["lbs_weights"][rows_], atol=1e-6)
        assert np.allclose(p.numpy(), 6.0 * npz["lbs_posedirs"][rows_], atol=1e-6)
        assert np.allclose(e.numpy(), 6.0 * npz["lbs_expressions"][rows_], atol=1e-6)
    s2 = cache.stage2_batch(0, 2, seed=1)
    assert s2.colors.min() >= -1 and s2.colors.max() <= 1 and s2.points.shape == (2, 160, 3)


def test_a_few_steps_lower_the_loss(toy_cache, head, tmp_path):
    from pipeline.model.ganhead import GANHead

    preset = tiny_preset()
    probe_cache = TrainingCache(toy_cache, GANHead(preset, 2, head).frame, TINY_SAMPLING)
    probe1 = probe_cache.stage1_batch(0, 2, seed=99)
    probe2 = probe_cache.stage2_batch(0, 2, seed=99)

    r1 = train(
        toy_cache, tmp_path, _config(1, 12, lr=3e-3, checkpoint_every=100), preset, head_model=head, progress=False
    )
    assert [r["step"] for r in r1.rows] == list(range(1, 13))
    model1 = model_from_checkpoint(load_checkpoint(r1.checkpoint), head)
    with torch.random.fork_rng(devices=[]):  # the initial model of seed 3, as the trainer builds it
        torch.manual_seed(3)
        fresh = GANHead(preset, 2, head, model1.frame)
    before = stage1_losses(fresh, probe1).total.item()
    after = stage1_losses(model1, probe1).total.item()
    assert after < before

    r2 = train(
        toy_cache, tmp_path, _config(2, 12, lr=1e-2, checkpoint_every=100), None, head_model=head, progress=False
    )
    model2 = model_from_checkpoint(load_checkpoint(r2.checkpoint), head)
    assert stage2_losses(model2, probe2).total.item() < stage2_losses(model1, probe2).total.item()
    # stage 2 leaves stage 1's parts untouched
    s1, s2 = model1.state_dict(), model2.state_dict()
    for name in s1:
        if name.startswith(("generator.", "occupancy_net.", "deformer.", "z_shape.")):
            assert torch.equal(s1[name], s2[name]), name
    assert (r1.stage_dir / "losses.png").stat().st_size > 0 and (r2.stage_dir / "losses.csv").is_file()


@pytest.mark.parametrize("stage", [1, 2])
def test_kill_and_resume_gives_the_uninterrupted_parameters(toy_cache, head, tmp_path, stage):
    preset = tiny_preset()
    runs = {}
    for name in ("straight", "killed"):
        out = tmp_path / name
        if stage == 2:
            train(toy_cache, out, _config(1, 2), preset, head_model=head, progress=False)
        runs[name] = out
    train(toy_cache, runs["straight"], _config(stage, 6), preset, head_model=head, progress=False)

    def die_at_5(step: int, row: dict) -> None:
        if step == 5:
            raise Killed

    with pytest.raises(Killed):  # checkpoints at 2 and 4, dies after step 5
        train(toy_cache, runs["killed"], _config(stage, 6), preset, head_model=head, progress=False, on_step=die_at_5)
    last = runs["killed"] / f"stage{stage}" / "last.safetensors"
    assert load_checkpoint(last).step == 4
    with pytest.raises(UserError, match="--resume"):
        train(toy_cache, runs["killed"], _config(stage, 6), preset, head_model=head, progress=False)
    result = train(toy_cache, runs["killed"], _config(stage, 6), preset, resume=True, head_model=head, progress=False)
    assert result.started_at == 4 and result.step == 6

    step_a, a = _state(runs["straight"] / f"stage{stage}" / "last.safetensors")
    step_b, b = _state(last)
    assert step_a == step_b == 6
    assert _max_diff(a, b) <= 1e-7
    rows_a = read_csv(runs["straight"] / f"stage{stage}" / "losses.csv")
    rows_b = read_csv(runs["killed"] / f"stage{stage}" / "losses.csv")
    assert [r["step"] for r in rows_b] == list(range(1, 7))
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]


def test_data_frame_keeps_the_scans_inside_the_generator_volume(toy_cache, head, tmp_path):
    from pipeline.training.dataset import data_frame

    frame = data_frame(toy_cache)
    cache = TrainingCache(toy_cache, frame, TINY_SAMPLING)
    batch = cache.stage1_batch(0, 2, seed=0)
    inside = batch.points[:, :160].abs().amax(dim=-1) <= 1.0
    assert float(inside.float().mean()) > 0.97  # near-surface points (σ noise may step past ±0.9)
    result = train(toy_cache, tmp_path, _config(1, 1, frame="data"), tiny_preset(), head_model=head, progress=False)
    assert load_checkpoint(result.checkpoint).frame == frame


def test_resume_refuses_changed_settings(toy_cache, head, tmp_path):
    train(toy_cache, tmp_path, _config(1, 2), tiny_preset(), head_model=head, progress=False)
    with pytest.raises(UserError, match="seed"):
        cfg = _config(1, 4, seed=4)
        train(toy_cache, tmp_path, cfg, tiny_preset(), resume=True, head_model=head, progress=False)
    with pytest.raises(UserError, match="stage-1 checkpoint not found"):
        train(toy_cache, tmp_path / "other", _config(2, 2), None, head_model=head, progress=False)


def test_face_fraction_draws_that_share_of_points_from_the_face(toy_cache, head):
    """With a face mask, 40 % of the near-surface and surface points come from the face region."""
    import dataclasses

    from pipeline.model.ganhead import GANHead

    frame = GANHead(tiny_preset(), 2, head).frame
    face = head.v_template[:, 2] > np.quantile(head.v_template[:, 2], 0.8)  # the front fifth stands in for a face
    spec = dataclasses.replace(TINY_SAMPLING, face_fraction=0.4, face_gate_m=1.0)
    focused = TrainingCache(toy_cache, frame, spec, face_vertices=face)
    plain = TrainingCache(toy_cache, frame, spec)
    near = TINY_SAMPLING.near

    def face_share(cache: TrainingCache) -> float:
        vertex = np.concatenate([cache.stage1_batch(s, 2, seed=1).lbs_vertex[:, :near].numpy() for s in range(5)])
        return float(face[vertex].mean())

    uniform_share = face_share(plain)
    assert uniform_share < 0.3
    assert face_share(focused) >= 0.4 + 0.6 * uniform_share - 0.05  # 40 % forced, the rest as before

    def surface_share(cache: TrainingCache) -> float:
        batch = cache.stage2_batch(0, 2, seed=1)
        hits = 0
        for b, row in enumerate(batch.index.tolist()):
            scan = focused._scan(row, 2)
            face_pts = {tuple(p) for p in scan["surface_points"][scan["surface_face"]].round(6).tolist()}
            hits += sum(tuple(p) in face_pts for p in batch.points[b].numpy().round(6).tolist())
        return hits / batch.points.shape[0] / batch.points.shape[1]

    assert surface_share(focused) >= 0.4 and surface_share(focused) > surface_share(plain) + 0.1


def test_template_bases_term_vanishes_when_c_reproduces_the_head_model(toy_cache, head):
    """The flame_template term compares C with each template vertex's own W, P, E (and nothing else)."""
    from torch import nn

    from pipeline.model.ganhead import GANHead
    from pipeline.model.networks import Bases
    from pipeline.training.losses import _canonical_flame

    model = GANHead(tiny_preset(), 2, head)
    batch = TrainingCache(toy_cache, model.frame, TINY_SAMPLING).stage1_batch(0, 2, seed=1)
    assert stage1_losses(model, batch).terms["flame_template"].item() > 1e-3  # an untrained C

    with torch.no_grad():
        v_0 = _canonical_flame(model, torch.zeros(1, 100))[0][0]
    targets = pseudo_ground_truth(model, torch.arange(len(v_0)))

    class Lookup(nn.Module):
        def forward(self, x_n: torch.Tensor) -> Bases:
            lead = x_n.shape[:-1]
            idx = torch.cdist(x_n.reshape(-1, 3), v_0).argmin(dim=1)
            w, p, e = (t[idx] for t in targets)
            return Bases(w.reshape(*lead, 5), p.reshape(*lead, 36, 3), e.reshape(*lead, 3, 50))

    model.deformer.bases_net = Lookup()
    assert stage1_losses(model, batch).terms["flame_template"].item() < 1e-10
