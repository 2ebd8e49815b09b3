"""The asset as an interface layer over a payload: ``<id>.usdc`` is what people open, ``<id>_payload.usdc``
holds the geometry.

The interface layer is a few hundred bytes: the stage metadata (``upAxis``, ``metersPerUnit``,
``defaultPrim``) and the root ``SkelRoot`` with its kind, ``assetInfo`` and ``extentsHint``
(GeomModelAPI, lod0's box in metres), and one payload arc to the full asset. A crowd or a DCC that
opens it unloaded (``Usd.Stage.LoadNone``) has the avatar's name, kind and bounds without opening
the payload file; loading composes everything (the ``LOD`` variant set, meshes, skeleton,
blendshapes, materials, ``ganhead:*`` metadata) exactly as the single-file asset has it. The
payload layer is itself a complete asset (same root prim), so tools that open it directly see
the same thing.
"""

from __future__ import annotations

from pathlib import Path

from pxr import Kind, Sdf, Usd, UsdGeom

from pipeline.atomic import atomic_path

PAYLOAD_SUFFIX = "_payload"


def payload_name(path: Path) -> str:
    """The payload file beside ``path``: ``<stem>_payload<suffix>``."""
    return f"{path.stem}{PAYLOAD_SUFFIX}{path.suffix}"


def write_interface(stage: Usd.Stage, path: Path, payload_file: str, fmt: str) -> Path:
    """Write the interface layer of the asset on ``stage`` (already saved as ``payload_file`` beside ``path``).

    Args:
        stage: the full asset (`exporters.usd.stage.build_stage`).
        path: the interface file to write (atomically).
        payload_file: the payload's file name, relative to ``path``'s folder.
        fmt: ``usdc`` or ``usda``.

    Returns:
        ``path``.
    """
    root = stage.GetDefaultPrim()
    layer = Sdf.Layer.CreateAnonymous(f".{fmt}")
    layer.defaultPrim = root.GetName()
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.GetStageUpAxis(stage))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, UsdGeom.GetStageMetersPerUnit(stage))
    layer.documentation = "ganhead avatar: interface layer; the asset is in the payload"
    spec = Sdf.PrimSpec(layer, root.GetName(), Sdf.SpecifierDef, root.GetTypeName())
    spec.kind = Usd.ModelAPI(root).GetKind() or Kind.Tokens.component
    spec.assetInfo = root.GetAssetInfo()
    spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["GeomModelAPI"]))
    extents = UsdGeom.ModelAPI(root).GetExtentsHintAttr().Get()
    attr = Sdf.AttributeSpec(spec, "extentsHint", Sdf.ValueTypeNames.Float3Array, Sdf.VariabilityUniform)
    attr.default = extents
    spec.payloadList.prependedItems.append(Sdf.Payload(f"./{payload_file}"))
    args = {"format": fmt} if path.suffix.lower() == ".usd" else {}
    with atomic_path(path, suffix=path.suffix) as tmp:
        if not layer.Export(str(tmp), args=args):
            raise OSError(f"{path}: USD export failed")
    return path
