"""`StageRegistry` (an object; lazy entry points; duplicates are errors), `StageGraph`, stage metadata checks."""

from __future__ import annotations

import importlib.metadata
from collections.abc import Mapping

import pytest

import pipeline.runner.registry as registry_module
from pipeline.runner import MODE_STAGES, GraphError, StageGraph, StageRegistry, StageRegistryError
from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings
from pipeline.stages import BUILTIN_STAGES


def make_stage(
    stage_name: str, inputs: tuple[str, ...], outputs: tuple[str, ...], attrs: dict | None = None
) -> type[Stage]:
    def run(self, inputs: Mapping[str, Artifact], settings: StageSettings, ctx: StageContext) -> dict[str, dict]:
        return {o: {} for o in self.outputs}

    body = {"__doc__": f"Fake {stage_name}.", "name": stage_name, "version": 1, "inputs": inputs, "outputs": outputs}
    return type(f"Fake{stage_name.title()}", (Stage,), {**body, "run": run, **(attrs or {})})


A = make_stage("alpha", ("avatar",), ("a",))
B = make_stage("beta", ("a",), ("b",))


BUILTIN_NAMES = [
    "bake", "export", "extract", "fit", "head", "lod", "preview", "read_codes", "rig", "sample", "unwrap", "validate"
]  # fmt: skip
MODEL_SIDE = ("extract", "lod", "unwrap", "bake", "rig", "export", "validate", "preview")


def test_builtin_stage_inventory():
    assert sorted(BUILTIN_STAGES) == BUILTIN_NAMES
    assert StageRegistry(entry_points=False).names() == BUILTIN_NAMES
    assert MODE_STAGES["head"] == ("head", "export", "validate", "preview")
    assert MODE_STAGES["sample"] == ("sample", *MODEL_SIDE) and MODE_STAGES["fit"] == ("fit", *MODEL_SIDE)
    assert MODE_STAGES["codes"] == ("read_codes", *MODEL_SIDE)
    for name, cls in BUILTIN_STAGES.items():
        assert cls.name == name and cls.summary() and cls.version >= 1


@pytest.mark.parametrize("mode", ["sample", "fit", "codes"])
def test_model_side_graphs_run_in_the_order_their_inputs_give(mode: str):
    graph = StageGraph.build([BUILTIN_STAGES[n] for n in MODE_STAGES[mode]])
    assert graph.names == list(MODE_STAGES[mode])
    assert graph.producers["codes"] == MODE_STAGES[mode][0] and graph.producers["asset"] == "rig"
    # a texture size or padding change (unwrap's settings) reruns from unwrap; a LOD budget change from lod
    assert graph.downstream("unwrap") == ["unwrap", "bake", "rig", "export", "validate", "preview"]
    assert graph.downstream("lod") == ["lod", *graph.downstream("unwrap")]


def test_a_registry_without_builtins_holds_only_what_is_registered():
    reg = StageRegistry(builtins=False, entry_points=False)
    reg.register(A)
    reg.register(B)
    assert reg.names() == ["alpha", "beta"] and reg.get("beta") is B and "head" not in reg
    other = StageRegistry(builtins=False, entry_points=False)
    assert other.names() == []  # no global state between registries


def test_duplicate_names_name_both_origins():
    reg = StageRegistry(builtins=False, entry_points=False)
    reg.register(A, "first place")
    twin = make_stage("alpha", ("avatar",), ("x",))
    with pytest.raises(StageRegistryError) as err:
        reg.register(twin, "second place")
    assert "'alpha' registered twice" in err.value.message
    assert "first place" in err.value.message and "second place" in err.value.message


@pytest.mark.parametrize(
    ("attrs", "needle"),
    [
        ({"name": "Bad-Name"}, "name must match"),
        ({"version": 0}, "version must be an int"),
        ({"outputs": ()}, "declares no outputs"),
        ({"inputs": ["a"]}, "inputs must be a tuple"),
        ({"publish": ("zzz",)}, "publish names artifacts"),
        ({"__doc__": None}, "one-line docstring"),
    ],
)
def test_bad_stage_metadata_is_refused(attrs, needle):
    cls = make_stage("gamma", ("avatar",), ("g",), attrs)
    with pytest.raises(StageRegistryError) as err:
        StageRegistry(builtins=False, entry_points=False).register(cls)
    assert needle in err.value.message


def test_settings_must_forbid_unknown_keys():
    from pydantic import BaseModel

    class Loose(BaseModel):
        x: int = 1

    with pytest.raises(StageRegistryError, match="forbid unknown keys"):
        StageRegistry(builtins=False, entry_points=False).register(
            make_stage("loose", ("avatar",), ("l",), {"Settings": Loose})
        )


class _EntryPoint:
    def __init__(self, name: str, value: str, obj: object) -> None:
        self.name, self.value, self.obj = name, value, obj

    def load(self) -> object:
        return self.obj


def test_entry_points_are_read_lazily_and_checked(monkeypatch):
    calls: list[str] = []

    def fake_entry_points(group: str):
        calls.append(group)
        return [_EntryPoint("alpha", "pkg.mod:Alpha", A), _EntryPoint("broken", "pkg.mod:NotAStage", object)]

    monkeypatch.setattr(importlib.metadata, "entry_points", fake_entry_points)
    reg = StageRegistry(builtins=False)
    assert calls == []  # nothing is read at construction
    with pytest.raises(StageRegistryError) as err:
        reg.names()
    assert calls == [registry_module.ENTRY_POINT_GROUP]
    assert "entry point broken = pkg.mod:NotAStage" in err.value.message and "subclass of" in err.value.message


def test_an_entry_point_clashing_with_a_builtin_is_an_error(monkeypatch):
    head = make_stage("head", ("avatar",), ("asset",))
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: [_EntryPoint("head", "x:Head", head)])
    with pytest.raises(StageRegistryError) as err:
        StageRegistry().names()
    assert (
        "'head' registered twice" in err.value.message
        and "builtin" in err.value.message
        and "x:Head" in err.value.message
    )


def test_graph_orders_by_declared_inputs():
    c = make_stage("gamma", ("a", "b"), ("c",))
    graph = StageGraph.build([c, B, A])
    assert graph.names == ["alpha", "beta", "gamma"]
    assert graph.downstream("beta") == ["beta", "gamma"] and graph.downstream("alpha") == ["alpha", "beta", "gamma"]


def test_graph_errors_name_the_stages():
    with pytest.raises(GraphError, match="needs artifact 'a', which no stage"):
        StageGraph.build([B])
    with pytest.raises(GraphError, match="output by both stage 'alpha' and 'twin'"):
        StageGraph.build([A, make_stage("twin", ("avatar",), ("a",))])
    loop1, loop2 = make_stage("one", ("y",), ("x",)), make_stage("two", ("x",), ("y",))
    with pytest.raises(GraphError, match="cycle"):
        StageGraph.build([loop1, loop2])
