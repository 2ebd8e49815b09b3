"""``rig``: the rig from GANHead's learned bases, and the `AvatarAsset` that the exporters write.

At every LOD vertex C(D(x, β)) gives the skin weights W (4 influences kept), the 50 expression
bases E and the 36 pose-corrective bases P; they become ``exp_*``, ``pose_*`` and the 52 ARKit
blendshapes (the head model's ARKit maps), the bind points are the canonical points minus the pose
correctives at the canonical pose, and the skeleton is FLAME's at J(β) bound in the canonical pose
(`pipeline.stages._rigging.rig_lods` over `pipeline.geometry.rig`). With the atlases (``uvs``) and
baked maps (``textures``) this makes the avatar's `AvatarAsset` (metres, Y up, face +Z), stored as
the ``asset`` artifact (`pipeline.runner.asset_io.save_asset`, textures copied in).

``metadata``: source, seed (sampled) or scan id (fitted), latent hash, β, the run's model hash,
LOD budgets and counts, and ``build`` (extraction and per-LOD facts; no timings, so equal inputs
give byte-identical assets).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field

from pipeline.runner.stage import Artifact, Stage, StageContext, StageFailed, StageSettings

if TYPE_CHECKING:
    from pathlib import Path

    import numpy as np

    from pipeline.asset import LodMesh
    from pipeline.geometry.rig import LodRig
    from pipeline.geometry.uv import UvLayout


def lod_mesh(
    name: str,
    faces: np.ndarray,
    face_parts: dict[str, np.ndarray],
    rig: LodRig,
    layout: UvLayout,
    normals: np.ndarray,
    textures: dict[str, Path],
) -> LodMesh:
    """One LOD of the asset from its rig, atlas, normals and texture files (asset frame)."""
    import numpy as np

    from pipeline.asset import LodMesh

    return LodMesh(
        name=name,
        points=rig.points,
        faces=np.asarray(faces).astype(np.int32),
        uvs=layout.uvs,
        uv_faces=layout.uv_faces,
        joint_indices=rig.joint_indices,
        joint_weights=rig.joint_weights,
        normals=normals,
        blendshapes=rig.blendshapes,
        textures=textures,
        face_parts=face_parts,
    )


def asset_metadata(
    betas: np.ndarray, budgets: list[int], meshes: list[LodMesh], metadata: dict[str, Any] | None
) -> dict[str, Any]:
    """``AvatarAsset.metadata`` before ``build``: β, the LOD budgets and reached counts, then ``metadata``."""
    import numpy as np

    return {
        "betas": [float(b) for b in np.asarray(betas, dtype=np.float32)],
        "lod_face_budgets": [int(b) for b in budgets],
        "lod_faces": [m.n_faces for m in meshes],
        **(metadata or {}),
    }


class RigSettings(StageSettings):
    """The rig: skin weights, blendshapes and skeleton from the learned bases."""

    mouth_weights: Literal["template", "learned"] = Field(
        "template",
        description="Skin weights at the mouth. template: near the head model's lips (within 25-40 mm of "
        "their centre and 6-10 mm of its skin) C's weights are blended towards the head model's own, so "
        "the upper lip follows the head and the lower lip the jaw; learned: C's weights everywhere "
        "(the paper's).",
    )


class RigStage(Stage):
    """Rig every LOD from the learned bases (skin weights, expression, pose and ARKit shapes) and assemble the asset."""

    name = "rig"
    version = 6
    Settings = RigSettings
    section = "rig"
    inputs = ("codes", "surface", "lods", "uvs", "textures")
    outputs = ("asset",)

    def run(self, inputs: Mapping[str, Artifact], settings: RigSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.asset import AvatarAsset, RigMaps
        from pipeline.geometry.attributes import vertex_normals
        from pipeline.runner.asset_io import save_asset
        from pipeline.stages._artifacts import CHUNK, avatar_fields, load_codes, load_lods, load_uvs, one_torch_thread
        from pipeline.stages._rigging import mouth_skin, rig_lods, rigid_joints

        codes, _ = load_codes(inputs["codes"], ctx.avatar.id)
        lods = load_lods(inputs["lods"])
        layouts = load_uvs(inputs["uvs"])
        textures = inputs["textures"]
        baked = textures.meta["lods"]
        if not len(lods) == len(layouts) == len(baked):
            raise StageFailed(f"{len(lods)} LODs, {len(layouts)} UV atlases and {len(baked)} baked LODs")
        head = ctx.resource("head_model")
        rig_maps = RigMaps.of_head_model(head)
        with one_torch_thread():
            fields = avatar_fields(ctx, codes)
            rigid = [rigid_joints(level) for level in lods]
            mouth = mouth_skin(fields, head) if settings.mouth_weights == "template" else None
            skeleton, rigs = rig_lods(fields, [level.points for level in lods], CHUNK, rig_maps, rigid, mouth)
        meshes = []
        for level, layout, rig, facts in zip(lods, layouts, rigs, baked, strict=True):
            files = {role: textures.path / rel for role, rel in facts["files"].items()}
            normals = vertex_normals(rig.points, level.faces)
            meshes.append(lod_mesh(level.name, level.faces, level.part_faces(), rig, layout, normals, files))
        info = codes.info
        extra = {"source": info["source"], "latent_hash": info["latent_hash"], "model_hash": ctx.model_hash}
        if info["source"] == "sample":
            extra["seed"] = int(info["seed"])
        if info.get("scan"):
            extra["scan"] = str(info["scan"])
        if info["source"] == "codes":  # the provenance the codes file records (`ganhead sample`: seed, fit: scan)
            recorded = info.get("info", {})
            if isinstance(recorded.get("seed"), int) and not isinstance(recorded.get("seed"), bool):
                extra["seed"] = int(recorded["seed"])
            if isinstance(recorded.get("scan"), str) and recorded["scan"]:
                extra["scan"] = recorded["scan"]
        surface = inputs["surface"].meta
        skip = ("part_names", "grid", "spacing", "albedo", "scan_albedo_fraction", "surface")
        build = {k: v for k, v in surface.items() if k not in skip}
        extra["albedo"] = surface.get("albedo", "model")
        extra["surface"] = surface.get("surface", "model")
        build["lods"] = [{k: v for k, v in f.items() if k != "files"} for f in baked]
        metadata = {
            **asset_metadata(fields.betas, [level.budget for level in lods], meshes, extra),
            "build": build,
        }
        asset = AvatarAsset(ctx.avatar.id, meshes, skeleton, rig_maps, metadata)
        save_asset(asset, ctx.output_dir("asset"))
        return {
            "asset": {
                "content_hash": asset.content_hash(),
                "latent_hash": info["latent_hash"],
                "lods": [{"name": m.name, "points": m.n_points, "faces": m.n_faces} for m in meshes],
            }
        }
