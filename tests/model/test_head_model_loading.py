"""Loaders: npz round trip, FLAME pickles without chumpy, refusal of malicious pickles, order."""

from __future__ import annotations

import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.errors import UserError
from pipeline.model.head_model import EMBEDDED_MODEL, load_head_model, resolve_model_path
from pipeline.testing.tiny_head import tiny_head_model


def test_npz_round_trip_keeps_every_array(tmp_path):
    model = tiny_head_model()
    path = model.save_npz(tmp_path / "m.npz")
    back = load_head_model(path)
    for name in ("v_template", "faces", "shapedirs", "posedirs", "j_regressor", "weights", "parents"):
        assert np.array_equal(getattr(back, name), getattr(model, name)), name
    assert back.landmarks == model.landmarks and back.metadata == model.metadata
    assert len(back.sha256) == 64


def _flame_dict(model):
    kintree = np.array([[2**32 - 1, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64)
    return {
        "v_template": model.v_template.astype(np.float64),
        "f": model.faces.astype(np.uint32),
        "shapedirs": model.shapedirs.astype(np.float64),
        "posedirs": model.posedirs.astype(np.float64),
        "J_regressor": sp.csc_matrix(model.j_regressor.astype(np.float64)),
        "weights": model.weights.astype(np.float64),
        "kintree_table": kintree,
        "bs_style": "lbs",
    }


class Ch:
    """Pickles like ``chumpy.ch.Ch`` does: the array in the state's ``x``."""

    def __init__(self, x=None):
        self.x = x

    def __reduce__(self):
        return (Ch, (), {"x": self.x, "_dirty_vars": set()})

    def __setstate__(self, state):
        self.__dict__.update(state)


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A stand-in `chumpy` module so a pickle can reference chumpy.ch.Ch like the real files."""
    ch_mod = types.ModuleType("chumpy.ch")
    monkeypatch.setattr(Ch, "__module__", "chumpy.ch")
    ch_mod.Ch = Ch
    pkg = types.ModuleType("chumpy")
    pkg.ch = ch_mod
    monkeypatch.setitem(sys.modules, "chumpy", pkg)
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch_mod)
    return Ch


def test_flame_pickle_with_chumpy_arrays_loads_without_chumpy(tmp_path, fake_chumpy):
    model = tiny_head_model()
    data = _flame_dict(model)
    data["shapedirs"] = fake_chumpy(data["shapedirs"])
    data["v_template"] = fake_chumpy(data["v_template"])
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(pickle.dumps(data, protocol=2))
    sys.modules.pop("chumpy.ch")
    sys.modules.pop("chumpy")
    back = load_head_model(path)
    assert np.allclose(back.shapedirs, model.shapedirs) and np.allclose(back.v_template, model.v_template)
    assert np.allclose(back.j_regressor, model.j_regressor)
    assert back.parents.tolist() == [-1, 0, 1, 1, 1]


class _Payload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


class _OpenPayload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


@pytest.mark.parametrize("payload_cls", [_Payload, _OpenPayload])
def test_malicious_pickle_is_refused_and_never_runs(tmp_path, payload_cls):
    target = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": payload_cls(str(target))}, protocol=2))
    with pytest.raises(UserError, match="refused global"):
        load_head_model(path)
    assert not target.exists()


def test_missing_key_and_bad_shape_name_the_field(tmp_path):
    data = _flame_dict(tiny_head_model())
    del data["weights"]
    np.savez(tmp_path / "a.npz", **{k: (v.toarray() if sp.issparse(v) else v) for k, v in data.items()})
    with pytest.raises(UserError, match=r"a.npz: missing FLAME key\(s\) weights"):
        load_head_model(tmp_path / "a.npz")
    data = _flame_dict(tiny_head_model())
    data["shapedirs"] = data["shapedirs"][:, :, :150]
    np.savez(tmp_path / "b.npz", **{k: (v.toarray() if sp.issparse(v) else v) for k, v in data.items()})
    with pytest.raises(UserError, match=r"shapedirs: expected shape \(162, 3, 400\), got \(162, 3, 150\)"):
        load_head_model(tmp_path / "b.npz")


def test_truncated_and_foreign_files_are_user_errors(tmp_path):
    good = tmp_path / "g.pkl"
    good.write_bytes(pickle.dumps(_flame_dict(tiny_head_model()), protocol=2))
    bad = tmp_path / "t.pkl"
    bad.write_bytes(good.read_bytes()[:200])
    with pytest.raises(UserError, match="t.pkl"):
        load_head_model(bad)
    foreign = tmp_path / "model.txt"
    foreign.write_text("x")
    with pytest.raises(UserError, match="unsupported head-model file type"):
        load_head_model(foreign)
    with pytest.raises(UserError, match="not found"):
        load_head_model(tmp_path / "nope.npz")


def test_loader_order_explicit_then_env_then_embedded(tmp_path, monkeypatch):
    env_file = tiny_head_model().save_npz(tmp_path / "env.npz")
    monkeypatch.delenv("FLAME_MODEL_PATH", raising=False)
    assert resolve_model_path(None) == (EMBEDDED_MODEL, True)
    monkeypatch.setenv("FLAME_MODEL_PATH", str(env_file))
    assert resolve_model_path(None) == (env_file, False)
    assert resolve_model_path(tmp_path / "x.npz") == (tmp_path / "x.npz", False)
    assert load_head_model().source == str(env_file)
