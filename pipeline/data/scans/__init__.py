"""Real-scan ingest: read textured head scans and their FLAME parameters into the model frame.

Formats
    - OBJ (+ MTL + texture images): read by the parser here, so positions keep their own
      topology (a UV seam does not split vertices). Polygons are fan-triangulated; negative
      (relative) indices, ``v x y z r g b`` vertex colours and several materials are supported
      (several textures are packed into one atlas, a colour-only material becomes a solid tile;
      ``Kd`` is ignored where ``map_Kd`` is given, as most exporters write a default ``Kd``).
    - PLY (vertex colours, or a ``comment TextureFile``), GLB / glTF (base-colour texture ×
      factor, or ``COLOR_0``): read with trimesh, ``process=False`` so nothing is merged; glTF node
      transforms are applied.
    - FLAME parameters: ``.npz`` (``allow_pickle=False``), ``.json`` or ``.pkl`` (through the
      restricted unpickler `pipeline.model.flame_pickle.load_flame_pickle`), with the keys
      ``betas`` (≤ 100, or 150 = 100 shape + 50 expression when ``expression`` is absent; with
      ``expression`` given, longer shapes are cut to GANHead's first 100),
      ``expression`` (≤ 50; more are cut to GANHead's first 50), ``pose`` (15, radians axis-angle:
      root, neck, jaw, left eye, right eye), ``scale`` (default 1), ``transl`` (3, default 0).

Dataset layouts (`list_dataset`)
    - ours: ``DIR/index.csv`` (``id,identity,expression,hair_family``; without it, every
      sub-folder is a scan) and ``DIR/<id>/<id>.{obj,ply,glb,gltf}`` with an optional
      ``DIR/<id>/<id>_flame.{npz,json,pkl}``.
    - FaceVerse, as GANHead reads it: ``DIR/faceverse_dataset/<id>/<id>.obj`` and
      ``DIR/flame_params/<id>_flame.pkl``.

Ids are untrusted: they must match ``^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$`` and contain no ``..``;
a scan folder or referenced file must stay inside the dataset folder (texture paths that do not
exist are retried as a bare file name next to the OBJ, which rescues absolute paths written by
other machines).

Normalisation into the model frame (metres, Y up, face towards +Z, subject's left +X, origin at
the head model's root joint), recorded as `Normalization` (``v = scale · R · p + translation``)
so results map back to the scan's own frame and units:
    1. FaceVerse layout only: GANHead's steps (docs/data.md §2.1) first: flip y and z (R = diag(1, −1, −1))
       and subtract the z mid-range. FLAME parameters of that layout refer to this frame.
    2. With FLAME parameters: invert ``p_scan = scale · v + transl``, i.e. ``v = (p − transl) / scale``.
    3. Without (unfitted scans): detect the unit from the longest bbox side L: the one factor of
       1 (m), 0.1 (dm), 0.01 (cm) or 0.001 (mm) that makes L·factor fall in [0.1 m, 1 m) (a head is
       0.15-0.4 m tall, a bust up to ~0.6 m wide), then centre the bbox in x and z. The y axis is
       only scaled: a bust's height depends on where it was cut, so no y origin is guessed.
       The scan is assumed Y up, face +Z; `ganhead data fit-flame` estimates the rest.

A bad scan raises `ScanError` (``<path>: <field>: <what was wrong>``): unreadable or truncated,
NaN/Inf, no faces, index out of range, missing material or texture file, a flat or degenerate
sheet, or a mesh whose inside cannot be decided by the winding number
(`pipeline.data.occupancy.check_inside`). Inward-wound faces are flipped, with a warning.
Truncation shows as a malformed last OBJ record (too few corners, mixed or empty index forms),
an OBJ that ends inside a record while some of its vertices are used by no face, fewer PLY
records than the header declares, a binary length error, or a mesh missing enough faces that
its inside cannot be decided; a file cut exactly at a line break late in its face list can
still load as a nearly complete mesh.

Modules (one job each): `common` (ids, limits, `ScanError`, `SkippedScan`, containment of
referenced files), `flame_params`, `records` (`Normalization`, `Scan`), `textures` (images and
atlases), `obj` (OBJ + MTL), `ply_gltf` (PLY / GLB / glTF through trimesh), `load`
(`load_scan`), `dataset` (`list_dataset`, `iter_dataset`). Import the public names from here.
"""

from __future__ import annotations

from pipeline.data.scans.common import (
    FACEVERSE_FLIP,
    FITTED_EXTENT_M,
    HEAD_EXTENT_M,
    INDEX_COLUMNS,
    MAX_TEXTURE_PIXELS,
    MESH_SUFFIXES,
    N_BETAS,
    N_EXPRESSION,
    PARAM_SUFFIXES,
    POSE_DIM,
    SAFE_ID,
    UNIT_FACTORS,
    ScanError,
    SkippedScan,
    is_safe_id,
)
from pipeline.data.scans.dataset import DatasetListing, DatasetScan, ScanEntry, iter_dataset, list_dataset
from pipeline.data.scans.flame_params import (
    FlameParams,
    flame_params_from_mapping,
    load_flame_params,
    save_flame_params,
    write_npz,
)
from pipeline.data.scans.load import load_scan
from pipeline.data.scans.obj import read_obj
from pipeline.data.scans.ply_gltf import read_trimesh
from pipeline.data.scans.records import Normalization, Scan
from pipeline.data.scans.textures import read_texture

__all__ = [
    "FACEVERSE_FLIP",
    "FITTED_EXTENT_M",
    "HEAD_EXTENT_M",
    "INDEX_COLUMNS",
    "MAX_TEXTURE_PIXELS",
    "MESH_SUFFIXES",
    "N_BETAS",
    "N_EXPRESSION",
    "PARAM_SUFFIXES",
    "POSE_DIM",
    "SAFE_ID",
    "UNIT_FACTORS",
    "DatasetListing",
    "DatasetScan",
    "FlameParams",
    "Normalization",
    "Scan",
    "ScanEntry",
    "ScanError",
    "SkippedScan",
    "flame_params_from_mapping",
    "is_safe_id",
    "iter_dataset",
    "list_dataset",
    "load_flame_params",
    "load_scan",
    "read_obj",
    "read_texture",
    "read_trimesh",
    "save_flame_params",
    "write_npz",
]
