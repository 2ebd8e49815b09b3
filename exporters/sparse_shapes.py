"""Sparse blendshapes: only the points a shape moves by at least a stated bound are written.

The bound applies to the offset **as written**, i.e. the displacement at file weight 1 (after the
``_pos``/``_neg`` split's scale, `exporters.usd.blendshape_split`): a point whose offset is
shorter than ``min_offset`` metres is left out of the shape's ``pointIndices`` (USD) or sparse
accessor (glTF). Every file states its bound (USD ``ganhead:blendshapeMinOffset`` on the root,
glTF ``asset.extras.ganhead.blendshapeMinOffset``) and ``ganhead validate`` checks it holds.
At weight w a dropped point is off by less than ``w · min_offset`` (weights of split shapes are
in [0, 1]). A shape that would lose every point keeps its single largest offset, so every named
shape (the 52 ARKit names a face-capture rig drives, every FLAME coefficient) still exists in
every file; the validator allows an offset below the bound only in such a one-point shape.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np

DEFAULT_MIN_OFFSET_M = 5e-5  # 0.05 mm
T = TypeVar("T")


def drop_small_offsets(shapes: Sequence[T], min_offset: float) -> list[T]:
    """Each shape (a dataclass with ``offsets`` (K, 3) metres and ``point_indices`` (K,)) without its small offsets.

    Args:
        shapes: written shapes (`ExportShape`, `MorphTarget`, `BlendShape`).
        min_offset: metres; offsets shorter than this are dropped (0 keeps every non-zero offset).

    Returns:
        the shapes in the same order; a non-empty shape keeps at least its largest offset.
    """
    out: list[Any] = []
    for shape in shapes:
        offsets = np.asarray(shape.offsets, dtype=np.float32)
        length = np.linalg.norm(offsets.astype(np.float64), axis=1)
        keep = length >= min_offset if min_offset > 0 else length > 0
        if not keep.any() and len(length):
            keep[int(np.argmax(length))] = True  # the shape stays present (see the module docstring)
        if keep.all():
            out.append(shape)
            continue
        out.append(
            dataclasses.replace(
                shape,
                offsets=offsets[keep],
                point_indices=np.asarray(shape.point_indices, np.int32)[keep],
            )
        )
    return out
