"""Avatar metadata on the SkelRoot: ``ganhead:*`` custom attributes, declared in ``customData``.

The attributes are plain custom attributes (``custom uniform``), so any tool reads them without
our plugin; the root's ``customData["ganhead"]`` names the metadata version and lists them
(``{"metadata": "ganhead-avatar/2", "attributes": [...]}``, `docs/usd-gltf.md`). Files before
version 2 also put ``GanheadAvatarAPI`` in ``apiSchemas``; that schema is known only where this
package registered it, so a studio's tools saw an unregistered schema and an empty
``GetAppliedSchemas()``: it is no longer applied.

The codeless schema (``plugInfo.json`` + ``generatedSchema.usda``) lives in ``schemas/usd/`` (the source of
truth) and ships as package data in ``exporters/usd/schema/``. usd-core only learns a codeless
schema if its plugin is registered **before the schema registry is first used** (defining a
prim or querying ``Usd.SchemaRegistry`` does that), so this module registers it on import and
``exporters.usd`` imports this module first. Writing never depends on the registration: every
attribute is authored with its schema type, so the file is the same either way.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Plug, Sdf, Usd, Vt

from pipeline.asset import RigMaps
from pipeline.errors import UserError

SCHEMA_NAME = "GanheadAvatarAPI"
WEIGHT_MODES = ("split", "signed")

# attribute name → (Sdf type, AvatarAsset.metadata key or None when authored from elsewhere)
ATTRIBUTES: dict[str, tuple[Sdf.ValueTypeName, str | None]] = {
    "ganhead:source": (Sdf.ValueTypeNames.String, "source"),
    "ganhead:seed": (Sdf.ValueTypeNames.Int64, "seed"),
    "ganhead:scan": (Sdf.ValueTypeNames.String, "scan"),
    "ganhead:latentHash": (Sdf.ValueTypeNames.String, "latent_hash"),
    "ganhead:betas": (Sdf.ValueTypeNames.FloatArray, "betas"),
    "ganhead:modelHash": (Sdf.ValueTypeNames.String, "model_hash"),
    "ganhead:blendshapeWeightMode": (Sdf.ValueTypeNames.Token, None),
    "ganhead:lodFaceBudgets": (Sdf.ValueTypeNames.IntArray, "lod_face_budgets"),
    "ganhead:arkitNames": (Sdf.ValueTypeNames.TokenArray, None),
    "ganhead:arkitToExpression": (Sdf.ValueTypeNames.FloatArray, None),
    "ganhead:arkitToPose": (Sdf.ValueTypeNames.FloatArray, None),
    "ganhead:blendshapeMinOffset": (Sdf.ValueTypeNames.Float, None),
}
METADATA_VERSION = "ganhead-avatar/2"
MIN_OFFSET_ATTR = "ganhead:blendshapeMinOffset"  # metres: no written blendshape offset is shorter

_registered: bool | None = None


def schema_dir() -> Path:
    """The folder holding the packaged ``plugInfo.json`` and ``generatedSchema.usda``."""
    return Path(str(resources.files("exporters.usd") / "schema"))


def register_schema() -> bool:
    """Register the ``GanheadAvatarAPI`` plugin with usd-core (idempotent).

    Returns:
        True when the schema definition is available in this process; False when the schema
        registry was already built before registration (then call this earlier, e.g. import
        ``exporters.usd`` before opening any stage).
    """
    global _registered
    if _registered is None:
        Plug.Registry().RegisterPlugins(str(schema_dir()))
        _registered = True
    return schema_available()


def schema_available() -> bool:
    """Whether usd-core knows ``GanheadAvatarAPI`` in this process."""
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SCHEMA_NAME) is not None


def _metadata_value(asset_id: str, key: str, value: Any, type_name: Sdf.ValueTypeName) -> Any:
    where = f"asset {asset_id}: metadata[{key!r}]"
    if type_name == Sdf.ValueTypeNames.String:
        return str(value)
    if type_name == Sdf.ValueTypeNames.Int64:
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise UserError(f"{where}: expected an integer seed, got {value!r}")
        return int(value)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(arr)):
        raise UserError(f"{where}: expected finite numbers, got {value!r}")
    if type_name == Sdf.ValueTypeNames.IntArray:
        if np.any(arr != np.round(arr)) or np.any(arr < 0):
            raise UserError(f"{where}: expected non-negative integers, got {value!r}")
        return Vt.IntArray([int(x) for x in arr])
    return Vt.FloatArray.FromNumpy(arr.astype(np.float32))


def write_avatar_metadata(
    prim: Usd.Prim,
    asset_id: str,
    metadata: Mapping[str, Any],
    weight_mode: str,
    rig_maps: RigMaps | None = None,
    min_offset: float | None = None,
) -> None:
    """Author the avatar facts on ``prim`` as ``ganhead:*`` custom attributes, listed in its customData.

    Args:
        prim: the asset's SkelRoot.
        asset_id: used in error messages.
        metadata: ``AvatarAsset.metadata`` (source, seed or scan, latent_hash, betas, model_hash,
            optional lod_face_budgets); keys that are absent are not authored.
        weight_mode: ``split`` or ``signed``.
        rig_maps: ARKit → (ψ, θ) maps, authored row-major when given.
        min_offset: the sparse-blendshape bound in metres (`exporters.sparse_shapes`), when given.
    """
    if weight_mode not in WEIGHT_MODES:
        raise UserError(f"asset {asset_id}: blendshape_weights: expected one of {WEIGHT_MODES}, got {weight_mode!r}")
    for name, (type_name, key) in ATTRIBUTES.items():
        if key is None or metadata.get(key) is None:
            continue
        value = _metadata_value(asset_id, key, metadata[key], type_name)
        prim.CreateAttribute(name, type_name, custom=True, variability=Sdf.VariabilityUniform).Set(value)

    def create(name: str) -> Usd.Attribute:
        return prim.CreateAttribute(name, ATTRIBUTES[name][0], custom=True, variability=Sdf.VariabilityUniform)

    create("ganhead:blendshapeWeightMode").Set(weight_mode)
    if min_offset is not None:
        create(MIN_OFFSET_ATTR).Set(float(min_offset))
    if rig_maps is not None:
        n = len(rig_maps.arkit_names)
        to_expr = np.asarray(rig_maps.arkit_to_expression, dtype=np.float32)
        to_pose = np.asarray(rig_maps.arkit_to_pose, dtype=np.float32)
        if to_expr.ndim != 2 or to_expr.shape[0] != n or to_pose.shape != (n, 15):
            raise UserError(
                f"asset {asset_id}: rig_maps: expected ({n}, E) and ({n}, 15) matrices, "
                f"got {to_expr.shape} and {to_pose.shape}"
            )
        create("ganhead:arkitNames").Set(Vt.TokenArray(list(rig_maps.arkit_names)))
        create("ganhead:arkitToExpression").Set(Vt.FloatArray.FromNumpy(to_expr.reshape(-1)))
        create("ganhead:arkitToPose").Set(Vt.FloatArray.FromNumpy(to_pose.reshape(-1)))
    authored = [n for n in ATTRIBUTES if prim.GetAttribute(n).HasAuthoredValue()]
    prim.SetCustomDataByKey("ganhead", {"metadata": METADATA_VERSION, "attributes": Vt.StringArray(authored)})


def read_avatar_metadata(prim: Usd.Prim) -> dict[str, Any]:
    """The authored ``ganhead:*`` attributes of ``prim`` as plain Python values.

    Returns:
        attribute name without the ``ganhead:`` prefix → str, int, or list of numbers/strings.
    """
    out: dict[str, Any] = {}
    for name in ATTRIBUTES:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            continue
        value = attr.Get()
        if isinstance(value, str | int | float):
            out[name.split(":", 1)[1]] = value
        else:
            out[name.split(":", 1)[1]] = list(value)
    return out


def read_rig_maps(prim: Usd.Prim, where: str) -> RigMaps:
    """The ARKit rig maps authored on an asset's SkelRoot.

    Args:
        prim: the SkelRoot with ``GanheadAvatarAPI``.
        where: file name for error messages.

    Returns:
        RigMaps with (N, E) ``arkit_to_expression`` and (N, 15) ``arkit_to_pose`` float32.
    """
    names_attr = prim.GetAttribute("ganhead:arkitNames")
    if not names_attr or not names_attr.HasAuthoredValue():
        raise UserError(
            f"{where}: {prim.GetPath()} has no ganhead:arkitNames / arkitToExpression / arkitToPose "
            "(the ARKit rig maps); ARKit sequences and the demo need an asset exported with rig maps"
        )
    names = tuple(str(n) for n in names_attr.Get())
    n = len(names)
    to_expr = np.asarray(prim.GetAttribute("ganhead:arkitToExpression").Get() or [], dtype=np.float32)
    to_pose = np.asarray(prim.GetAttribute("ganhead:arkitToPose").Get() or [], dtype=np.float32)
    if n == 0 or to_expr.size % n or to_pose.size != n * 15:
        raise UserError(
            f"{where}: {prim.GetPath()}.ganhead:arkitToExpression/arkitToPose: expected {n}×E and {n}×15 "
            f"values, got {to_expr.size} and {to_pose.size}"
        )
    return RigMaps(names, to_expr.reshape(n, -1), to_pose.reshape(n, 15))


register_schema()
