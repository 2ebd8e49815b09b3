"""The ``LOD`` variant set: one variant per LOD mesh, each holding that LOD's Geom and Looks."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pxr import Usd

VARIANT_SET = "LOD"


def author_lod_variants(prim: Usd.Prim, names: Sequence[str], author: Callable[[int, str], None]) -> Usd.VariantSet:
    """Create ``LOD`` on ``prim`` and call ``author(index, name)`` inside each variant.

    Args:
        prim: the SkelRoot.
        names: variant names, finest first (``lod0`` … ``lodN``).
        author: defines that LOD's prims; its edits land in the variant.

    Returns:
        the variant set, with the selection left at ``names[0]``.
    """
    vset = prim.GetVariantSets().AddVariantSet(VARIANT_SET)
    for name in names:
        vset.AddVariant(name)
    for index, name in enumerate(names):
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            author(index, name)
    vset.SetVariantSelection(names[0])
    return vset


def select_lod(prim: Usd.Prim, name: str) -> None:
    """Switch the ``LOD`` selection of ``prim`` (in the current edit target)."""
    vset = prim.GetVariantSets().GetVariantSet(VARIANT_SET)
    if name not in vset.GetVariantNames():
        raise KeyError(f"{prim.GetPath()}: no LOD variant {name!r} (have {vset.GetVariantNames()})")
    vset.SetVariantSelection(name)
