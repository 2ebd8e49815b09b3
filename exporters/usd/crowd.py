"""``OUT/crowd.usda``: every delivered avatar of a run in one scene, as payloads on a grid.

One prim per placement under ``/Crowd`` (an ``assembly``): it carries the avatar's file as a
**payload** (so a DCC can open the crowd unloaded and load avatars on demand) and, when known, the
avatar's box as ``extentsHint`` (GeomModelAPI), so an unloaded crowd still draws its bounds, is
``instanceable`` (avatars are never edited through the crowd, so a renderer may share their
prototypes), and selects one variant of the asset's ``LOD`` variant set. The placement's
transform is a single ``xformOp:translate`` on that prim, on the ground plane of the avatars'
up axis; the crowd layer repeats the avatars' ``upAxis`` and ``metersPerUnit`` so that it
composes without a unit or axis change.

The layer is authored with Sdf alone (nothing is composed while writing), in placement order,
with paths relative to the crowd file, so the same placements give the same text.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pxr import Gf, Kind, Sdf, UsdGeom, Vt

from exporters.defaults import UP_AXIS
from pipeline.errors import UserError

CROWD_PRIM = "Crowd"
LOD_VARIANT_SET = "LOD"


@dataclass(frozen=True)
class Placement:
    """One avatar in the crowd.

    Attributes:
        name: the prim name under ``/Crowd`` (the avatar id: a valid USD identifier).
        asset: the avatar's USD file, relative to the crowd file's folder (posix).
        lod: the ``LOD`` variant to select (``lod0`` …).
        position: (x, y, z) of the avatar's origin in metres, in the crowd's frame.
        extent: ((min x, y, z), (max x, y, z)) of the avatar's lod0 box in its own frame, metres; or None.
    """

    name: str
    asset: str
    lod: str
    position: tuple[float, float, float]
    extent: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None


def crowd_text(
    path: str | Path,
    placements: Sequence[Placement],
    *,
    up_axis: str = UP_AXIS,
    meters_per_unit: float = 1.0,
    instanceable: bool = True,
    doc: str = "",
) -> Path:
    """The crowd layer as ``.usda`` text.

    Args:
        path: the file it is for (messages only); asset paths in ``placements`` are relative to its folder.
        placements: one per avatar, in the order they are authored.
        up_axis: ``Y`` or ``Z``, as the avatars' own stages.
        meters_per_unit: as the avatars' own stages.
        instanceable: mark each placement instanceable.
        doc: the layer's documentation string.

    Returns:
        the layer's text (deterministic for the same arguments).

    Raises:
        UserError: an invalid prim name, two placements with one name, or an unknown up axis.
    """
    path = Path(path)
    if up_axis not in ("Y", "Z"):
        raise UserError(f"{path}: up_axis: expected Y or Z, got {up_axis!r}")
    # Authored on the layer alone (Sdf): composing the payloads here would only open every avatar.
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.defaultPrim = CROWD_PRIM
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, up_axis)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, float(meters_per_unit))
    if doc:
        layer.documentation = doc
    root = Sdf.PrimSpec(layer, CROWD_PRIM, Sdf.SpecifierDef, "Xform")
    root.kind = Kind.Tokens.assembly
    seen: set[str] = set()
    for place in placements:
        if not Sdf.Path.IsValidIdentifier(place.name) or place.name in seen:
            raise UserError(f"{path}: placement {place.name!r}: expected a unique USD identifier")
        seen.add(place.name)
        prim = Sdf.PrimSpec(root, place.name, Sdf.SpecifierDef)  # typed by the payload (SkelRoot)
        prim.payloadList.prependedItems.append(Sdf.Payload(place.asset))
        prim.variantSelections[LOD_VARIANT_SET] = place.lod  # the variant set itself comes from the payload
        if instanceable:
            prim.instanceable = True
        if place.extent is not None:  # bounds while the payload is unloaded
            prim.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["GeomModelAPI"]))
            hint = Sdf.AttributeSpec(prim, "extentsHint", Sdf.ValueTypeNames.Float3Array, Sdf.VariabilityUniform)
            hint.default = Vt.Vec3fArray([Gf.Vec3f(*map(float, corner)) for corner in place.extent])
        translate = Sdf.AttributeSpec(prim, "xformOp:translate", Sdf.ValueTypeNames.Double3)
        translate.default = Gf.Vec3d(*(float(c) + 0.0 for c in place.position))
        order = Sdf.AttributeSpec(prim, "xformOpOrder", Sdf.ValueTypeNames.TokenArray, Sdf.VariabilityUniform)
        order.default = Vt.TokenArray(["xformOp:translate"])
    return layer.ExportToString()
