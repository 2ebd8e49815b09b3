"""Builders of tiny scans in every ingest format, posed from the tiny FLAME-layout test model.

Not a test module: the data tests import it (pytest puts this folder on ``sys.path``).
Geometry is the tiny model (an ellipsoid head, 642 vertices at subdivision 3) posed with a random
identity; textures are a 16×16 PNG whose top half (v > 0.5) is red and bottom half blue, with
v growing with height, so colour lookups can be checked for orientation.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch
import trimesh
from PIL import Image
from trimesh.exchange.obj import export_obj
from trimesh.visual.material import PBRMaterial

from pipeline.data.scans import FlameParams, save_flame_params
from pipeline.model.flame import FlameLayer
from pipeline.model.head_model import HeadModel
from pipeline.testing.tiny_head import tiny_head_model

RED = (1.0, 0.0, 0.0)
BLUE = (0.0, 0.0, 1.0)


def save_tiny_model(path: Path, subdivisions: int = 3) -> Path:
    """The tiny head model as an ``.npz`` (so it has a file sha256, like a real model)."""
    return tiny_head_model(subdivisions=subdivisions).save_npz(path)


def random_params(seed: int) -> FlameParams:
    """A random identity with a small jaw opening and neck turn; scale 1, transl 0."""
    rng = np.random.default_rng(seed)
    pose = np.zeros(15, np.float32)
    pose[3:6] = rng.normal(0, 0.05, 3)
    pose[6] = 0.1
    return FlameParams(
        betas=rng.normal(0, 1, 100).astype(np.float32),
        expression=rng.normal(0, 0.5, 50).astype(np.float32),
        pose=pose,
    )


def posed_vertices(model: HeadModel, params: FlameParams) -> np.ndarray:
    """(V, 3) float64 vertices v(β, ψ, θ) of the model, metres."""
    layer = FlameLayer(model).double()
    with torch.no_grad():
        out = layer(
            torch.from_numpy(params.betas.astype(np.float64))[None],
            torch.from_numpy(params.expression.astype(np.float64))[None],
            torch.from_numpy(params.pose.astype(np.float64))[None],
        )
    return out.vertices[0].numpy()


def height_uvs(vertices: np.ndarray) -> np.ndarray:
    """(V, 2) UVs: u around the vertical axis, v from 0 at the lowest vertex to 1 at the highest."""
    u = 0.5 + np.arctan2(vertices[:, 0], vertices[:, 2]) / (2 * np.pi)
    v = (vertices[:, 1] - vertices[:, 1].min()) / np.ptp(vertices[:, 1])
    return np.stack([u, v], axis=1)


def two_tone_image() -> Image.Image:
    """16×16 RGB: top half red, bottom half blue."""
    img = np.zeros((16, 16, 3), np.uint8)
    img[:8] = (255, 0, 0)
    img[8:] = (0, 0, 255)
    return Image.fromarray(img)


def write_index(root: Path, ids: list[str]) -> None:
    lines = ["id,identity,expression,hair_family"] + [f"{i},,," for i in ids]
    (root / "index.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_obj_scan(folder: Path, scan_id: str, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """``<id>.obj`` + ``<id>.mtl`` + PNG texture (trimesh's OBJ writer)."""
    folder.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=height_uvs(vertices), image=two_tone_image())
    text, files = export_obj(mesh, include_texture=True, mtl_name=f"{scan_id}.mtl", return_texture=True)
    path = folder / f"{scan_id}.obj"
    path.write_text(text, encoding="utf-8")
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return path


def write_ply_scan(folder: Path, scan_id: str, vertices: np.ndarray, faces: np.ndarray, rgb=(200, 100, 50)) -> Path:
    """``<id>.ply`` with uniform vertex colours (uint8)."""
    folder.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual.vertex_colors = np.tile([*rgb, 255], (len(vertices), 1)).astype(np.uint8)
    path = folder / f"{scan_id}.ply"
    mesh.export(path)
    return path


def write_glb_scan(folder: Path, scan_id: str, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """``<id>.glb`` with a PBR base-colour texture (factor 1)."""
    folder.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    material = PBRMaterial(baseColorTexture=two_tone_image(), baseColorFactor=[255, 255, 255, 255])
    mesh.visual = trimesh.visual.TextureVisuals(uv=height_uvs(vertices), material=material)
    path = folder / f"{scan_id}.glb"
    mesh.export(path)
    return path


def write_flame_pickle(path: Path, params: FlameParams, scale: float, transl: np.ndarray) -> Path:
    """A FaceVerse-style ``<id>_flame.pkl``: pose (15), betas (150 = 100 shape + 50 expression), scale, transl."""
    data = {
        "pose": params.pose.astype(np.float32)[None],
        "betas": np.concatenate([params.betas, params.expression]).astype(np.float32)[None],
        "scale": np.asarray([scale], np.float32),
        "transl": np.asarray(transl, np.float32)[None],
    }
    with path.open("wb") as fh:
        pickle.dump(data, fh, protocol=2)
    return path


def write_dataset(root: Path, model: HeadModel, ids_formats: list[tuple[str, str]], seed: int = 0) -> dict:
    """A dataset of fitted scans in our layout; returns {id: FlameParams}."""
    faces = np.asarray(model.faces, np.int64)
    params_by_id = {}
    for k, (scan_id, fmt) in enumerate(ids_formats):
        params = random_params(seed + k)
        verts = posed_vertices(model, params)
        folder = root / scan_id
        {"obj": write_obj_scan, "ply": write_ply_scan, "glb": write_glb_scan}[fmt](folder, scan_id, verts, faces)
        save_flame_params(folder / f"{scan_id}_flame.npz", params)
        params_by_id[scan_id] = params
    write_index(root, [i for i, _ in ids_formats])
    return params_by_id


def write_bad_corpus(root: Path, model: HeadModel) -> dict[str, str]:
    """Two good scans and one of each kind of bad scan, all with FLAME parameters.

    Returns:
        {id: a fragment its one-line skip reason must contain}.
    """
    write_dataset(root, model, [("good_obj", "obj"), ("good_ply", "ply")])
    faces = np.asarray(model.faces, np.int64)
    verts = posed_vertices(model, random_params(9))
    bad: dict[str, str] = {}

    obj = write_obj_scan(root / "truncated", "truncated", verts, faces)
    text = obj.read_text()
    cut = text.index("\nf ", len(text) // 2) + 9  # inside a face record, past half the file
    obj.write_text(text[:cut])
    bad["truncated"] = "truncated.obj: line"

    obj = write_obj_scan(root / "nan_vertex", "nan_vertex", verts, faces)
    lines = obj.read_text().splitlines()
    first_v = next(i for i, line in enumerate(lines) if line.startswith("v "))
    lines[first_v + 5] = "v nan 0.0 0.1"
    obj.write_text("\n".join(lines) + "\n")
    bad["nan_vertex"] = "nan_vertex.obj: vertices: 1 vertices have NaN/Inf"

    write_obj_scan(root / "no_texture", "no_texture", verts, faces)
    next((root / "no_texture").glob("*.png")).unlink()
    bad["no_texture"] = "no_texture.mtl: map_Kd: texture file"

    (root / "no_faces").mkdir()
    trimesh.PointCloud(verts).export(root / "no_faces" / "no_faces.ply")
    bad["no_faces"] = "no_faces.ply: faces: no faces"

    (root / "fbx_scan").mkdir()
    (root / "fbx_scan" / "fbx_scan.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    bad["fbx_scan"] = "fbx_scan.fbx: format: unsupported mesh format '.fbx'"

    sheet = trimesh.creation.box(extents=(0.2, 0.25, 0.2)).subdivide().subdivide()
    keep = sheet.triangles_center[:, 2] > 0.099  # only the front face of the box: an open sheet
    write_ply_scan(root / "sheet", "sheet", sheet.vertices, sheet.faces[keep])
    bad["sheet"] = "sheet.ply: faces: "

    for scan_id in bad:
        save_flame_params(root / scan_id / f"{scan_id}_flame.npz", random_params(3))
    ids = ["good_obj", "good_ply", *bad, "../escape", "a/b"]
    write_index(root, ids)
    bad["../escape"] = "index.csv: row 9: id: '../escape' is not a safe scan id"
    bad["a/b"] = "index.csv: row 10: id: 'a/b' is not a safe scan id"
    return bad
