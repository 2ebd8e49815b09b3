"""Checkpoints: safetensors round trip, a pickled object is refused and never runs, head-model check."""

from __future__ import annotations

import pickle

import pytest
import torch

from pipeline.errors import UserError
from pipeline.model.ganhead import GANHead
from pipeline.testing.tiny_head import tiny_head_model
from pipeline.training.checkpoint import (
    head_model_digest,
    load_checkpoint,
    model_from_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)
from pipeline.training.toy_cache import tiny_preset


class Evil:
    """Unpickling this touches a marker file (it stands for running arbitrary code)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def _model(head, seed: int = 0) -> GANHead:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = GANHead(tiny_preset(), 3, head)
    with torch.no_grad():
        model.z_shape.weight.normal_()
        model.z_color.weight.normal_()
    return model


def test_round_trip_rebuilds_the_preset_variant_and_weights(tmp_path, head):
    model = _model(head)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.z_shape.weight.sum().backward()
    opt.step()
    names = [n for n, _ in model.named_parameters()]
    path = save_checkpoint(
        tmp_path / "a.safetensors",
        model,
        head_model_sha256=head_model_digest(head),
        stage=1,
        step=7,
        scan_ids=["a", "b", "c"],
        optimizer=opt,
        param_names=names,
        rng={"torch": torch.get_rng_state()},
        train_config={"seed": 1},
    )
    ckpt = load_checkpoint(path)
    assert ckpt.preset == model.preset and ckpt.n_codes == 3 and ckpt.step == 7 and ckpt.stage == 1
    assert ckpt.scan_ids == ["a", "b", "c"] and ckpt.frame == model.frame and ckpt.param_names == names
    rebuilt = model_from_checkpoint(ckpt, head)
    for (k, a), (_, b) in zip(model.state_dict().items(), rebuilt.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert torch.allclose(ckpt.code_stats.std["z_shape"], model.z_shape.weight.std(dim=0, correction=0))
    opt2 = torch.optim.Adam(rebuilt.parameters(), lr=1e-3)
    opt2.load_state_dict(ckpt.optimizer_state_dict())
    saved, restored = opt.state_dict()["state"], opt2.state_dict()["state"]
    assert saved.keys() == restored.keys() and saved
    for index, entries in saved.items():
        for key, value in entries.items():
            assert torch.equal(value, restored[index][key]), (index, key)
    # another head model is refused by name
    with pytest.raises(UserError, match="head model"):
        model_from_checkpoint(ckpt, tiny_head_model(seed=1))


def test_export_keeps_the_model_and_drops_the_optimiser(tmp_path, head):
    from pipeline.training.checkpoint import export_checkpoint

    model = _model(head)
    opt = torch.optim.Adam(model.parameters())
    model.z_shape.weight.sum().backward()
    opt.step()
    src = save_checkpoint(tmp_path / "train.safetensors", model, head_model_sha256="", stage=2, step=3, optimizer=opt)
    dst = export_checkpoint(src, tmp_path / "slim.safetensors")
    slim = load_checkpoint(dst)
    assert not slim.optimizer_state and slim.stage == 2 and slim.step == 3
    assert dst.stat().st_size < src.stat().st_size
    rebuilt = model_from_checkpoint(slim, head)
    pairs = zip(model.state_dict().values(), rebuilt.state_dict().values(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs)


def test_weights_only_torch_file_in_the_documented_layout_loads(tmp_path, head):
    src = load_checkpoint(save_checkpoint(tmp_path / "a.safetensors", _model(head), head_model_sha256=""))
    from safetensors import safe_open

    with safe_open(str(tmp_path / "a.safetensors"), framework="pt") as fh:
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
        meta = fh.metadata()["ganhead"]
    torch.save({"tensors": tensors, "metadata": meta}, tmp_path / "a.pt")
    ckpt = load_checkpoint(tmp_path / "a.pt")
    assert ckpt.preset == src.preset and ckpt.model_state.keys() == src.model_state.keys()


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("name", ["evil.pt", "evil.pkl", "evil.ckpt", "evil.safetensors", "evil.zip_torch.pt"])
def test_a_malicious_pickle_is_refused_and_never_runs(tmp_path, name):
    marker = tmp_path / "pwned"
    path = tmp_path / name
    if "zip_torch" in name:
        torch.save({"tensors": {}, "metadata": Evil(marker)}, path)  # torch's zip format with a pickled object
    else:
        path.write_bytes(pickle.dumps(Evil(marker)))
    assert not marker.exists()
    with pytest.raises(UserError) as err:
        load_checkpoint(path)
    assert not marker.exists(), "the pickle ran"
    assert str(path) in err.value.message and "\n" not in err.value.message


def test_other_files_are_user_errors(tmp_path):
    (tmp_path / "x.bin").write_bytes(b"\x00" * 16)
    with pytest.raises(UserError, match="unsupported checkpoint type"):
        load_checkpoint(tmp_path / "x.bin")
    torch.save({"w": torch.zeros(2)}, tmp_path / "plain.pt")
    with pytest.raises(UserError, match="weights-only"):
        load_checkpoint(tmp_path / "plain.pt")
    with pytest.raises(UserError, match="not found"):
        load_checkpoint(tmp_path / "missing.safetensors")
    with pytest.raises(UserError, match="ganhead train"):
        resolve_checkpoint(tmp_path / "missing.safetensors")
