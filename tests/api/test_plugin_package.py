"""A throwaway plug-in package, written from the README alone, runs through `ganhead run` and `ganhead validate`.

The package imports nothing but `pipeline.api`. It is made discoverable the way an installed
package is, by a ``.dist-info`` folder with ``entry_points.txt`` on the import path (what
``pip install`` writes), so the real entry-point lookup of both registries finds it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

PLUGIN = '''
"""ganhead_hello: a sidecar file per avatar, and a rule that every avatar names its skin mesh."""

from pipeline.api import AppliesTo, Artifact, Issue, Stage, StageContext, StageSettings, rule


class HelloSettings(StageSettings):
    greeting: str = "hello"


class HelloStage(Stage):
    """Write <id>_hello.txt next to the delivered files."""

    name = "hello"
    version = 1
    Settings = HelloSettings
    inputs = ("files",)
    outputs = ("hello",)
    publish = ("hello",)

    def run(self, inputs: dict[str, Artifact], settings: HelloSettings, ctx: StageContext) -> dict[str, dict]:
        usd = inputs["files"].meta["usd"]
        out = ctx.output_dir("hello") / f"{ctx.avatar.id}_hello.txt"
        out.write_text(f"{settings.greeting} {usd}\\n")
        return {"hello": {"file": out.name}}


@rule(
    name="hello:SkinMesh",
    doc="The avatar has a mesh called Head (its skin).",
    keywords={"usd", "hello"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_skin_mesh(asset) -> list[Issue]:
    root = asset.root()
    if root is None or not root.GetStage().GetPrimAtPath(root.GetPath().AppendPath("Geom/Head")):
        return [asset.issue("hello:SkinMesh", "Missing", root, "no Geom/Head mesh")]
    return []
'''

ENTRY_POINTS = """[ganhead.stages]
hello = ganhead_hello:HelloStage

[ganhead.rules]
skin_mesh = ganhead_hello:check_skin_mesh
"""


def _install(site: Path) -> None:
    (site / "ganhead_hello").mkdir(parents=True)
    (site / "ganhead_hello" / "__init__.py").write_text(PLUGIN)
    info = site / "ganhead_hello-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ganhead-hello\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)


def _ganhead(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])])}
    code = "import sys; from pipeline.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=600)


def test_a_plugin_stage_and_rule_run_through_the_cli(tmp_path):
    site = tmp_path / "site"
    _install(site)
    listed = _ganhead(site, "stages", "list")
    assert listed.returncode == 0 and "hello" in listed.stdout, listed.stderr
    config = {
        "batch": {"count": 1, "seed": 0},
        "source": {"mode": "head"},
        "lod": {"faces": [2000, 500]},
        "bake": {"texture_sizes": [128, 64]},
        "preview": {"size": 64},
        "executor": {"workers": 1},
        "stages": {"extra": ["hello"], "settings": {"hello": {"greeting": "bonjour"}}},
    }
    (tmp_path / "job.yaml").write_text(yaml.safe_dump(config))
    # the config model knows the plug-in: its settings are checked by `config check` and in the schema
    bad = {**config, "stages": {"extra": ["hello"], "settings": {"hello": {"greeting": ["a", "list"]}}}}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    refused = _ganhead(site, "config", "check", str(tmp_path / "bad.yaml"))
    assert (
        refused.returncode == 2 and "stages.settings.hello.greeting: Input should be a valid string" in refused.stderr
    )
    assert len(refused.stderr.strip().splitlines()) == 1, refused.stderr
    schema_file = tmp_path / "schema.json"
    assert _ganhead(site, "config", "schema", "--out", str(schema_file)).returncode == 0
    schema = json.loads(schema_file.read_text())
    table = schema["$defs"]["StageSettingsTable"]["properties"]
    assert schema["$defs"][table["hello"]["$ref"].split("/")[-1]]["properties"]["greeting"]["default"] == "hello"
    out = tmp_path / "out"
    run = _ganhead(site, "run", str(tmp_path / "job.yaml"), "--out", str(out))
    assert run.returncode == 0, run.stderr[-2000:]
    manifest = json.loads((out / "manifest.json").read_text())
    (avatar,) = manifest["avatars"]
    assert "hello" in manifest["stages"] and avatar["status"] == "ok"
    text = (out / avatar["id"] / f"{avatar['id']}_hello.txt").read_text()
    assert text.startswith("bonjour ") and text.strip().endswith(".usdc")
    report = tmp_path / "validate.json"
    checked = _ganhead(site, "validate", str(out / avatar["id"]), "--suite", "hello", "--json", str(report))
    assert checked.returncode == 0, checked.stderr[-2000:]
    doc = json.loads(report.read_text())
    assert "hello:SkinMesh" in json.dumps(doc)
    # the plug-in rule fails a file without the skin mesh: rename it and validate again
    from pxr import Usd

    usd = out / avatar["files"]["usd_payload"]  # the layer that holds the asset (its .usdc is an interface over it)
    stage = Usd.Stage.Open(str(usd))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD")
    for name in vset.GetVariantNames():
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            stage.RemovePrim(f"/{avatar['id']}/Geom/Head")
    broken = out / avatar["id"] / "broken.usda"
    stage.GetRootLayer().Export(str(broken))
    failed = _ganhead(site, "validate", str(broken), "--suite", "hello")
    assert failed.returncode == 1 and "hello:SkinMesh.Missing" in failed.stdout + failed.stderr
