"""``preview``: a thumbnail of each avatar, rendered from the exported file itself.

LOD0 is read back from the exported USD (``LOD`` variant ``lod0``: points, triangles, indexed
``st``) with the albedo texture its material binds, and drawn from a three-quarter view (yaw
25°) by the headless CPU rasteriser `pipeline.render` (numpy only): the whole stage, reading
the file back included, measured about 0.2 s at 256² on one shared core. Blender's Cycles, the
maintained alternative, measured 1.5 s at 256² and needs a 374 MB wheel that pins numpy < 2.
Reading the delivered file rather than the in-memory asset means the thumbnail shows what a
user will import. The batch's contact sheet is made by the runner from these thumbnails.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings


class PreviewSettings(StageSettings):
    """Thumbnails and the contact sheet."""

    enabled: bool = Field(True, description="Render a thumbnail per avatar and a contact sheet.")
    size: int = Field(256, ge=64, le=2048, description="Thumbnail size in pixels.")
    yaw_deg: float = Field(25.0, ge=-180.0, le=180.0, description="Camera yaw; positive shows the subject's left.")


def read_lod0(usd_path: Path) -> dict[str, np.ndarray]:
    """LOD0's render inputs from an exported asset file.

    Args:
        usd_path: a ``.usd``/``.usda``/``.usdc``/``.usdz`` written by `exporters.usd.export_usd`.

    Returns:
        ``points`` (V, 3) float32 (metres, asset frame), ``faces`` (F, 3) int32, ``uvs`` (T, 2)
        float32, ``uv_faces`` (F, 3) int32 and ``texture`` (H, W, 3) uint8 sRGB albedo.

    Raises:
        ValueError: the file lacks a mesh, triangles, ``st`` or a bound albedo texture.

    Every part mesh is read (skin, eyeballs, hair, clothing) and concatenated.
    """
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(usd_path), Usd.Stage.LoadAll)
    root = stage.GetDefaultPrim()
    if not root:
        raise ValueError(f"{usd_path}: no default prim")
    sets = root.GetVariantSets()
    if sets.HasVariantSet("LOD"):
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            sets.GetVariantSet("LOD").SetVariantSelection("lod0")
    meshes = [p for p in Usd.PrimRange(root) if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise ValueError(f"{usd_path}: no Mesh prim under {root.GetPath()}")
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    texture = None
    for prim in meshes:  # every part (skin, eyes, hair, clothing); they share the LOD's atlas
        mesh = UsdGeom.Mesh(prim)
        points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float32)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        if counts.size == 0 or np.any(counts != 3):
            raise ValueError(f"{usd_path}: {mesh.GetPath()}: expected triangles")
        faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int32).reshape(-1, 3)
        st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        if not st or not st.IsIndexed():
            raise ValueError(f"{usd_path}: {mesh.GetPath()}: expected an indexed primvars:st")
        uvs = np.asarray(st.Get(), dtype=np.float32)
        uv_faces = np.asarray(st.GetIndices(), dtype=np.int32).reshape(-1, 3)
        parts.append((points, faces, uvs, uv_faces))
        if texture is None:
            texture = _bound_albedo(usd_path, prim)
    if texture is None:
        raise ValueError(f"{usd_path}: {meshes[0].GetPath()}: no bound albedo (sRGB UsdUVTexture)")
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])
    uv_offsets = np.cumsum([0] + [len(p[2]) for p in parts])
    return {
        "points": np.concatenate([p[0] for p in parts]),
        "faces": np.concatenate([p[1] + o for p, o in zip(parts, offsets, strict=False)]).astype(np.int32),
        "uvs": np.concatenate([p[2] for p in parts]),
        "uv_faces": np.concatenate([p[3] + o for p, o in zip(parts, uv_offsets, strict=False)]).astype(np.int32),
        "texture": texture,
    }


def _bound_albedo(usd_path: Path, prim: Any) -> np.ndarray | None:
    """(H, W, 3) uint8 sRGB albedo of the material bound to ``prim``, or None (`exporters.usd.albedo`).

    Raises:
        ValueError: the albedo texture does not resolve.
    """
    from exporters.usd.albedo import bound_albedo

    try:
        return bound_albedo(prim)
    except FileNotFoundError as err:
        raise ValueError(f"{usd_path}: {err}: albedo texture does not resolve") from None


class PreviewStage(Stage):
    """Render a thumbnail of the exported LOD0 with its baked albedo (headless CPU rasteriser)."""

    name = "preview"
    version = 2
    Settings = PreviewSettings
    inputs = ("files", "report")
    outputs = ("thumbnail",)
    section = "preview"
    publish = ("thumbnail",)

    def run(self, inputs: Mapping[str, Artifact], settings: PreviewSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.render.camera import frame_head
        from pipeline.render.raster import render_mesh
        from pipeline.render.sheet import save_png

        files = inputs["files"]
        lod0 = read_lod0(files.path / files.meta["usd"])
        points = lod0["points"]
        image = render_mesh(
            points,
            lod0["faces"],
            uvs=lod0["uvs"],
            uv_faces=lod0["uv_faces"],
            texture=lod0["texture"],
            camera=frame_head(points, yaw_deg=settings.yaw_deg),
            size=(settings.size, settings.size),
        )
        name = f"{ctx.avatar.id}_thumb.png"
        save_png(ctx.output_dir("thumbnail") / name, image)
        return {"thumbnail": {"file": name, "size": settings.size}}
