"""Where a delivered avatar's bytes go: per LOD, part and blendshape set, in its USD and each glb.

    python tools/size_profile.py OUT/avatar_00000

USD: bytes of the array values authored in each ``LOD`` variant (the payload layer when the file is
an interface over one), split into each part's blendshape offsets by set (``exp``, ``pose``,
``arkit``) and the rest of the mesh; the crate format then compresses integer arrays further.
glb: bytes of each mesh's vertex attributes, indices and morph targets by set (sparse indices and
values). Textures: file sizes. Sizes in MB (10⁶ bytes).
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import numpy as np
from pxr import Sdf

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.validation.glb import read_glb  # noqa: E402


def _set_of(name: str) -> str:
    return "exp" if name.startswith("exp_") else "pose" if name.startswith("pose_") else "arkit"


def _usd_layer(path: Path) -> Sdf.Layer:
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    root = layer.GetPrimAtPath("/" + layer.defaultPrim)
    if "LOD" not in root.variantSets and root.payloadList.prependedItems:
        return _usd_layer(path.parent / root.payloadList.prependedItems[0].assetPath)
    return layer


def usd_profile(path: Path) -> Counter:
    """(lod, part, kind) → bytes, kind ``shapes:<set>`` or ``mesh``."""
    layer = _usd_layer(path)
    root = layer.GetPrimAtPath("/" + layer.defaultPrim)
    out: Counter = Counter()

    def walk(spec: Sdf.PrimSpec, lod: str, part: str) -> None:
        kind = f"shapes:{_set_of(spec.name)}" if spec.typeName == "BlendShape" else "mesh"
        for attr in spec.attributes:
            if attr.HasDefaultValue():
                try:
                    arr = np.asarray(attr.default)
                except (TypeError, ValueError):
                    continue
                if arr.dtype != object:
                    out[(lod, part, kind)] += arr.nbytes
        for child in spec.nameChildren:
            walk(child, lod, child.name if child.typeName == "Mesh" else part)

    for lod, variant in root.variantSets["LOD"].variants.items():
        walk(variant.primSpec, lod, "-")
    return out


def glb_profile(path: Path) -> Counter:
    """(mesh, kind) → bytes of the buffer views it uses."""
    glb = read_glb(path)
    doc = glb.json
    views, accessors = doc["bufferViews"], doc["accessors"]
    out: Counter = Counter()
    for mesh in doc.get("meshes", []):
        names = mesh.get("extras", {}).get("targetNames", [])
        for prim in mesh["primitives"]:
            for index in [*prim["attributes"].values(), prim.get("indices")]:
                if index is not None and "bufferView" in accessors[index]:
                    out[(mesh["name"], "mesh")] += views[accessors[index]["bufferView"]]["byteLength"]
            for name, target in zip(names, prim.get("targets", []), strict=False):
                acc = accessors[target["POSITION"]]
                parts = [
                    acc.get("bufferView"),
                    *(acc.get("sparse", {}).get(k, {}).get("bufferView") for k in ("indices", "values")),
                ]
                out[(mesh["name"], f"shapes:{_set_of(name)}")] += sum(
                    views[v]["byteLength"] for v in parts if v is not None
                )
    return out


def main(folder: Path) -> None:
    usd = next(p for p in sorted(folder.glob("*.usd*")) if "_payload" not in p.stem)
    print(f"{usd.name} + payload: {sum(p.stat().st_size for p in folder.glob('*.usd*')) / 1e6:.2f} MB on disk")
    for (lod, part, kind), n in sorted(usd_profile(usd).items()):
        print(f"  usd  {lod:5s} {part:9s} {kind:13s} {n / 1e6:7.3f}")
    for glb in sorted(folder.glob("*.glb")):
        print(f"{glb.name}: {glb.stat().st_size / 1e6:.2f} MB")
        for (mesh, kind), n in sorted(glb_profile(glb).items()):
            print(f"  glb  {mesh:9s} {kind:13s} {n / 1e6:7.3f}")
    for tex in sorted((folder / "textures").glob("*")):
        print(f"  tex  {tex.name:40s} {tex.stat().st_size / 1e6:7.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
