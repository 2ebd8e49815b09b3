"""``fit``: an avatar's codes fitted to a raw scan (``source.mode: fit``, paper eq. 16).

Per scan (one avatar each, `find_scans` lists them from ``source.scans``):

1. **Ingest** (`pipeline.data.scans.load_scan`): with a FLAME-layout parameter file next to the
   mesh (``<id>_flame.npz|json|pkl``) the scan is read straight into the model frame (metres).
   Without one, it is read as an unfitted scan (unit detected, centred) and the FLAME-layout head
   model is fitted to it first (`pipeline.data.fit_flame.fit_points` on area-uniform samples, with
   ``<id>_landmarks.json`` when present, ``fit.flame_iterations`` steps); the scan is then mapped
   into the fit's metric frame ``(p − t) / s``. Nothing is written next to the scan.
2. **Samples** (`pipeline.data.prepare.prepare_scan`, ``fit.points`` per set, the avatar's seed):
   occupancy, surface, normal and colour samples, exactly as training data are prepared.
3. **GANHead fit** (`pipeline.model.fitting.fit_scan`): the networks frozen, the codes start
   from the checkpoint's mean code and β, θ, ψ from the FLAME-layout fit; ``fit.steps`` geometry
   steps then ``fit.appearance_steps`` appearance steps, ``fit.batch`` samples per step.
4. **Scan samples** (``fit.surface`` or ``fit.albedo`` ``scan``): dense colour and normal samples of
   the scan, so the extract stage can lay the surface onto the scan and take its colours
   (`pipeline.build.scan_likeness`).

The ``codes`` artifact holds the fitted codes, β, ψ and θ and the losses before and after. A
scan that cannot be read or prepared (`pipeline.data.scans.ScanError`) stops its avatar with the
scan's one-line reason; the other avatars go on. The cache key covers the scan's content
(`ScanRef.sha256`), so an edited scan is fitted again.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from pipeline.data.fit_flame import DEFAULT_ITERATIONS as FLAME_FIT_ITERATIONS
from pipeline.errors import UserError
from pipeline.runner.cache import file_sha256
from pipeline.runner.stage import AVATAR, Artifact, Stage, StageContext, StageFailed, StageSettings

FLAME_SAMPLES = 20_000  # area-uniform scan samples of the FLAME-layout fit (`pipeline.data.fit_flame.N_SAMPLES`)


class FitSettings(StageSettings):
    """Scan fitting (source.mode fit, paper eq. 16)."""

    steps: int = Field(150, ge=0, le=100_000, description="Adam steps of the geometry phase (z_shape, β, θ, ψ).")
    appearance_steps: int = Field(
        150, ge=0, le=100_000, description="Adam steps of the appearance phase (z_detail, z_color)."
    )
    refine_flame: bool = Field(True, description="Also optimise the FLAME-layout β, θ, ψ (else keep the scan's fit).")
    points: int = Field(
        20_000, ge=100, le=2_000_000, description="Samples per set prepared from each scan (occupancy, surface)."
    )
    batch: int = Field(
        1000, ge=16, le=100_000, description="Near-surface and surface samples per Adam step (uniform ones: 1/8)."
    )
    flame_iterations: int = Field(
        FLAME_FIT_ITERATIONS, ge=10, le=100_000, description="FLAME-layout fitting steps for scans without parameters."
    )
    surface: Literal["scan", "model"] = Field(
        "scan",
        description="Where a fitted avatar's skin, hair and clothing shape come from: the model's surface laid onto "
        "the scan wherever the scan is within 8 mm (scan) or the model's surface as it is (model, the paper's).",
    )
    albedo: Literal["scan", "model"] = Field(
        "scan",
        description="Where a fitted avatar's albedo and detail normals come from: projected from the scan itself "
        "(scan) or the model's T and N (model). Skeleton, weights and blendshapes always come from the learned bases.",
    )


# ------------------------------------------------------------------------------------ the scans


@dataclass(frozen=True)
class ScanRef:
    """The scan an avatar fits (mode ``fit``), found without reading it (`FitStage.avatar_inputs`).

    Attributes:
        id: the scan id (safe as a file name).
        mesh: the mesh file.
        params: its FLAME-layout parameter file, or None (the fit stage fits them first).
        layout: ``ganhead`` or ``faceverse`` (`pipeline.data.scans.load_scan`).
        root: the folder referenced files must stay inside.
        sha256: sha256 over the scan's files (mesh, materials, textures, parameters), so an
            edited scan is fitted again.
        error: why the scan cannot be used (one line, e.g. an unsafe id), else None.
    """

    id: str
    mesh: str
    params: str | None
    layout: str
    root: str
    sha256: str
    error: str | None = None

    def facts(self) -> dict[str, Any]:
        """The JSON form (part of the ``avatar`` artifact's facts)."""
        return {
            "id": self.id,
            "mesh": self.mesh,
            "params": self.params,
            "layout": self.layout,
            "root": self.root,
            "sha256": self.sha256,
            "error": self.error,
        }


def scan_ref(entry: Any) -> ScanRef:
    """A `ScanRef` of a `pipeline.data.scans.ScanEntry`, its content hashed.

    The hash covers `ScanEntry.files` (mesh, materials, textures, parameters) and the landmarks
    file ``<id>_landmarks.json`` next to the mesh, each by name and sha256.
    """
    files = list(entry.files())
    landmarks = entry.mesh_path.parent / f"{entry.id}_landmarks.json"
    if landmarks.is_file():
        files.append(landmarks)
    digest = hashlib.sha256()
    for path in files:
        digest.update(f"{Path(path).name}\0{file_sha256(Path(path))}\n".encode())
    return ScanRef(
        id=entry.id,
        mesh=str(entry.mesh_path),
        params=None if entry.params_path is None else str(entry.params_path),
        layout=entry.layout,
        root=str(entry.root),
        sha256=digest.hexdigest(),
    )


def _params_next_to(mesh: Path) -> Path | None:
    from pipeline.data.scans import PARAM_SUFFIXES

    for suffix in PARAM_SUFFIXES:
        candidate = mesh.parent / f"{mesh.stem}_flame{suffix}"
        if candidate.is_file():
            return candidate
    return None


def find_scans(paths: list[Path], source: str = "config") -> list[ScanRef]:
    """The scans named by ``source.scans``, in order, one avatar each.

    Each entry is a mesh file (``.obj``, ``.ply``, ``.glb``, ``.gltf``, with an optional
    ``<stem>_flame.*`` next to it), a scan folder ``<id>/`` holding ``<id>.<mesh>``, or a dataset
    folder (`pipeline.data.scans.list_dataset`: ``index.csv`` or one sub-folder per scan, ours or
    the FaceVerse layout). Scans a dataset listing rejects (unsafe ids, missing meshes) become
    avatars that fail with the reason, so the batch reports them and exits 1; they come after
    the dataset's good scans, which keep their order.

    Raises:
        UserError: an entry that does not exist, is not a mesh, or holds no scan (one line naming
            ``source.scans[i]``).
    """
    from pipeline.data.scans import MESH_SUFFIXES, ScanEntry, is_safe_id, list_dataset

    refs: list[ScanRef] = []
    for i, raw in enumerate(paths):
        path = Path(raw)
        where = f"{source}: source.scans[{i}]: {path}"
        if path.is_file():
            if path.suffix.lower() not in MESH_SUFFIXES:
                raise UserError(f"{where}: expected a mesh ({', '.join(MESH_SUFFIXES)}), a scan folder or a dataset")
            entries = [ScanEntry(path.stem, 0, path, _params_next_to(path), "ganhead", path.parent)]
            skipped = []
        elif path.is_dir():
            mesh = next((path / f"{path.name}{s}" for s in MESH_SUFFIXES if (path / f"{path.name}{s}").is_file()), None)
            if mesh is not None:
                entries = [ScanEntry(path.name, 0, mesh, _params_next_to(mesh), "ganhead", path)]
                skipped = []
            else:
                listing = list_dataset(path)
                entries, skipped = listing.entries, listing.skipped
        else:
            raise UserError(f"{where}: no such file or folder")
        if not entries and not skipped:
            raise UserError(f"{where}: no scans found (expected <id>/<id>.obj|ply|glb|gltf or a dataset folder)")
        for entry in entries:
            if not is_safe_id(entry.id):
                line = f"{entry.mesh_path}: id: {entry.id!r} is not a safe scan id"
                refs.append(ScanRef(entry.id, str(entry.mesh_path), None, entry.layout, str(entry.root), "", line))
            else:
                refs.append(scan_ref(entry))
        for skip in skipped:  # after the good ones, so a broken scan does not renumber them
            refs.append(ScanRef(skip.id, skip.path, None, "ganhead", str(path), "", error=skip.line))
    return refs


# ----------------------------------------------------------------------------------------- the fit


def _finite(value: float) -> float | None:
    return round(float(value), 6) if math.isfinite(float(value)) else None


def _load(ref: ScanRef, head: Any, iterations: int) -> tuple[Any, dict[str, Any]]:
    """The scan in the model frame with FLAME-layout parameters, and how they were found.

    Raises:
        ScanError: the scan cannot be read.
        ValueError: a malformed landmarks file.
    """
    import dataclasses

    from pipeline.data.fit_flame import _read_landmarks, fit_points, sample_surface
    from pipeline.data.scans import FlameParams, load_scan

    mesh = Path(ref.mesh)
    root = Path(ref.root)
    if ref.params is not None:
        scan = load_scan(mesh, Path(ref.params), scan_id=ref.id, layout=ref.layout, root=root)
        return scan, {"from": "parameters", "file": Path(ref.params).name}
    raw = load_scan(mesh, None, scan_id=ref.id, layout=ref.layout, root=root)
    landmarks = _read_landmarks(mesh.parent / f"{ref.id}_landmarks.json", raw.normalization.to_model)
    points, normals = sample_surface(raw.vertices, raw.faces, FLAME_SAMPLES)
    res = fit_points(head, points, normals, iterations, landmarks)
    params = FlameParams(res.betas, res.expression, res.pose)
    scale, transl = float(res.scale), res.transl.astype(np.float64)
    scan = dataclasses.replace(raw, vertices=(raw.vertices - transl) / scale, flame=params)
    facts = {
        "from": "fit",
        "iterations": int(res.iterations),
        "landmarks": landmarks is not None,
        "face_mm": _finite(res.face_mm),
        "scan_mm": _finite(res.scan_mm),
        "scale": _finite(scale),
        "init": str(res.init),
    }
    return scan, facts


class FitStage(Stage):
    """Fit GANHead's codes (and β, θ, ψ) to the avatar's scan, fitting FLAME first when it has no parameters."""

    name = "fit"
    version = 4
    Settings = FitSettings
    section = "fit"
    inputs = (AVATAR,)
    outputs = ("codes",)

    @classmethod
    def avatar_inputs(cls, config: Any, source: str = "config") -> list[ScanRef]:
        """One avatar per scan of ``source.scans`` (`find_scans`)."""
        return find_scans(config.source.scans, source)

    def run(self, inputs: Mapping[str, Artifact], settings: FitSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.build.codes import AvatarCodes, latent_hash
        from pipeline.data.prepare import HeadFit, PrepareSettings, prepare_scan
        from pipeline.data.scans import ScanError
        from pipeline.model.fitting import FitConfig, fit_scan, fit_target_from_arrays
        from pipeline.model.sampling import mean_codes
        from pipeline.stages._artifacts import one_torch_thread, save_codes

        ref = ctx.avatar.scan_ref
        if ref is None:
            raise StageFailed(f"avatar {ctx.avatar.id}: no scan to fit (source.mode fit lists them in source.scans)")
        if ref.error is not None:
            raise StageFailed(ref.error)
        head = ctx.resource("head_model")
        trained = ctx.resource("ganhead")
        model = trained.model
        seed = ctx.avatar.seed
        try:
            scan, flame = _load(ref, head, settings.flame_iterations)
            arrays = prepare_scan(scan, HeadFit(head), PrepareSettings(points=settings.points, seed=seed))
        except ScanError as err:
            raise StageFailed(err.line) from err
        except ValueError as err:  # a malformed landmarks file
            raise StageFailed(str(err).splitlines()[0]) from err
        target = fit_target_from_arrays({k: np.asarray(v) for k, v in arrays.items()}, model.frame, ref.mesh)
        batch = settings.batch
        config = FitConfig(
            steps_geometry=settings.steps,
            steps_appearance=settings.appearance_steps,
            optimize_flame=settings.refine_flame,
            near=batch,
            uniform=max(1, batch // 8),
            surface=batch,
            surface_pool=4 * batch,
            eval_points=2 * batch,
            seed=seed,
        )
        with one_torch_thread():
            result = fit_scan(model, target, mean_codes(trained.code_stats), config)
        folder = ctx.output_dir("codes")
        codes = AvatarCodes(
            avatar_id=ctx.avatar.id,
            z_shape=result.codes.z_shape[0].numpy().astype(np.float32),
            z_detail=result.codes.z_detail[0].numpy().astype(np.float32),
            z_color=result.codes.z_color[0].numpy().astype(np.float32),
            betas=result.betas[0].numpy().astype(np.float64),
            path=folder,
        )
        facts = {
            "source": "fit",
            "scan": ref.id,
            "scan_file": Path(ref.mesh).name,
            "scan_sha256": ref.sha256,
            "latent_hash": latent_hash(codes),
            "flame": flame,
            "before": {k: _finite(v) for k, v in sorted(result.before.items())},
            "after": {k: _finite(v) for k, v in sorted(result.after.items())},
        }
        extra = {"expression": result.expression[0].numpy(), "pose": result.pose[0].numpy()}
        if "scan" in (settings.albedo, settings.surface):  # the extract stage wraps and colours from the scan
            from pipeline.build.scan_albedo import scan_samples

            samples = scan_samples(scan, seed=seed)
            extra.update(scan_points=samples.points, scan_colors=samples.colors, scan_normals=samples.normals)
        facts["albedo"] = settings.albedo
        facts["surface"] = settings.surface
        save_codes(folder, codes, extra, facts)
        return {"codes": facts}
