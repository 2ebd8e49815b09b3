"""Per-avatar parameters read back from the delivered USD file (what a reviewer filters a crowd by).

`avatar_params` opens ``OUT/<id>/<id>.usd*`` once, with ``lod0`` selected in memory, and returns:

- ``betas``: a summary of the identity coefficients β authored in ``ganhead:betas``: how many,
  their L2 norm and the first `BETA_HEAD` values;
- ``skin_tone``: the median sRGB albedo (0–255 and hex) over the skin part's lod0 triangles,
  sampled from the bound albedo texture at each triangle's UV centroid;
- ``parts``: the ``ganhead:part`` tokens present at lod0 (skin, eyes, hair, clothing), and
  ``hair`` (whether a hair part is present: the family is not known for sampled avatars);
- ``extent``: the lod0 bounding box (metres, the stage's frame) and ``up_axis`` /
  ``meters_per_unit`` of the stage, which the crowd layout needs.

File sizes are not read here: `file_sizes` takes them from the manifest's file list.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

PARAMS_VERSION = 1  # bump when what `avatar_params` returns changes (the manifest reuses older ones otherwise)
BETA_HEAD = 4
PART_ATTR = "ganhead:part"
PART_ORDER = ("skin", "left_eye", "right_eye", "hair", "clothing")  # parts listed in this order, others after
LOD_VARIANT_SET = "LOD"


def avatar_params(usd_path: str | Path) -> dict[str, Any]:
    """The parameters of one delivered avatar (see the module docstring).

    Args:
        usd_path: a ``.usd``/``.usda``/``.usdc``/``.usdz`` written by `exporters.usd.export_usd`.

    Returns:
        a JSON-ready dict: ``version``, ``betas``, ``skin_tone`` (None when no skin texture is
        bound), ``parts``, ``hair``, ``extent`` (``min``/``max`` (3,) metres), ``up_axis``,
        ``meters_per_unit``, ``lods`` (the ``LOD`` variant names, coarsest last).

    Raises:
        ValueError: the file has no default prim or no mesh at lod0.
    """
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(usd_path), Usd.Stage.LoadAll)
    root = stage.GetDefaultPrim()
    if not root:
        raise ValueError(f"{usd_path}: no default prim")
    lods: list[str] = []
    sets = root.GetVariantSets()
    if sets.HasVariantSet(LOD_VARIANT_SET):
        vset = sets.GetVariantSet(LOD_VARIANT_SET)
        lods = sorted(vset.GetVariantNames(), key=lambda n: (len(n), n))
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            vset.SetVariantSelection(lods[0])
    meshes = [p for p in Usd.PrimRange(root) if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise ValueError(f"{usd_path}: no Mesh prim under {root.GetPath()}")
    parts = []
    skin_tone = None
    for prim in meshes:
        attr = prim.GetAttribute(PART_ATTR)
        part = str(attr.Get()) if attr and attr.HasAuthoredValue() else prim.GetName()
        parts.append(part)
        if part == "skin" and skin_tone is None:
            skin_tone = _skin_tone(prim)
    bound = UsdGeom.Imageable(root).ComputeLocalBound(Usd.TimeCode.Default(), UsdGeom.Tokens.default_)
    box = bound.ComputeAlignedRange()
    betas = _betas(root)
    return {
        "version": PARAMS_VERSION,
        "betas": betas,
        "skin_tone": skin_tone,
        "parts": sorted(set(parts), key=lambda n: (PART_ORDER.index(n) if n in PART_ORDER else len(PART_ORDER), n)),
        "hair": "hair" in parts,
        "extent": {"min": _rounded(box.GetMin()), "max": _rounded(box.GetMax())},
        "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
        "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
        "lods": lods,
    }


def _rounded(vec: Any) -> list[float]:
    return [round(float(v), 5) for v in vec]


def _betas(root: Any) -> dict[str, Any] | None:
    attr = root.GetAttribute("ganhead:betas")
    if not attr or not attr.HasAuthoredValue():
        return None
    values = np.asarray(attr.Get(), dtype=np.float64)
    return {
        "count": int(values.size),
        "norm": round(float(np.linalg.norm(values)), 4),
        "head": [round(float(v), 4) for v in values[:BETA_HEAD]],
    }


def _skin_tone(prim: Any) -> dict[str, Any] | None:
    """Median sRGB albedo under the mesh's triangles (UV centroids), or None without a texture or UVs."""
    from pxr import UsdGeom

    st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    texture = _bound_albedo(prim)
    if not st or texture is None:
        return None
    uvs = np.asarray(st.Get(), dtype=np.float64)
    if uvs.size == 0:
        return None
    if st.IsIndexed():
        uvs = uvs[np.asarray(st.GetIndices(), dtype=np.int64)]
    interp = st.GetInterpolation()
    counts = np.asarray(UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get())
    if interp == UsdGeom.Tokens.faceVarying and np.all(counts == 3) and len(uvs) == 3 * len(counts):
        centroids = uvs.reshape(-1, 3, 2).mean(axis=1)
    else:
        centroids = uvs
    h, w = texture.shape[:2]
    u = np.clip(np.mod(centroids[:, 0], 1.0) * w, 0, w - 1).astype(np.int64)
    # USD st has v up; image row 0 is the top
    v = np.clip((1.0 - np.mod(centroids[:, 1], 1.0)) * h, 0, h - 1).astype(np.int64)
    rgb = np.median(texture[v, u, :3], axis=0).round().astype(int)
    return {"rgb": [int(c) for c in rgb], "hex": "#{:02x}{:02x}{:02x}".format(*(int(c) for c in rgb))}


def _bound_albedo(prim: Any) -> np.ndarray | None:
    """The prim's sRGB albedo (`exporters.usd.albedo.bound_albedo`), None when it has none or it does not resolve."""
    from exporters.usd.albedo import bound_albedo

    try:
        return bound_albedo(prim)
    except FileNotFoundError:
        return None


def file_sizes(out: Path, files: Mapping[str, Any]) -> dict[str, int]:
    """Bytes per role of a manifest entry's ``files`` (a list of files sums), plus ``total``.

    Roles are whatever the manifest lists (``usd``, ``glb``, ``thumbnail``, ``textures``, …), so
    new file kinds are counted without a change here; a file that is not there counts 0.
    """
    sizes: dict[str, int] = {}
    for role, value in files.items():
        paths = value if isinstance(value, list) else [value]
        sizes[role] = sum((out / p).stat().st_size for p in paths if isinstance(p, str) and (out / p).is_file())
    sizes["total"] = sum(sizes.values())
    return sizes
