"""``read_codes``: an avatar's codes read from a file (``source.mode: codes``, what ``ganhead build`` runs).

Per codes file (one avatar each, `find_codes_files` lists them from ``source.codes``): the file's
z_shape, z_detail, z_color and β (`pipeline.build.codes.read_codes`; what ``ganhead sample`` and
``ganhead fit`` write) become the ``codes`` artifact, and the rest of the graph is the one every
GANHead avatar goes through (extract → lod → unwrap → bake → rig → export → validate → preview),
so an avatar built from ``ganhead sample``'s codes equals the one ``ganhead run`` samples with
the same seed. The cache key covers the file's sha256, so an edited file is built again. A file
that cannot be read stops its avatar with one line; the others go on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import UserError
from pipeline.runner.cache import file_sha256
from pipeline.runner.stage import AVATAR, Artifact, Stage, StageContext, StageFailed, StageSettings


@dataclass(frozen=True)
class CodesRef:
    """A codes file an avatar is built from (mode ``codes``), found and hashed without parsing it.

    Attributes:
        mesh: the codes file (the runner records it as the avatar's input file).
        sha256: its sha256, so an edited file is built again.
        avatar_id: the id the file names (its name without ``_codes.*``, sanitised); the runner uses
            it when every file of the batch names a different one.
    """

    mesh: str
    sha256: str
    avatar_id: str

    def facts(self) -> dict[str, Any]:
        """The JSON form (part of the ``avatar`` artifact's facts)."""
        return {"codes": self.mesh, "sha256": self.sha256, "avatar_id": self.avatar_id}


def find_codes_files(paths: list[Path], source: str = "config") -> list[CodesRef]:
    """The codes files named by ``source.codes``, in order: each a file or a folder of ``<id>/<id>_codes.*``.

    Raises:
        UserError: an entry that does not exist or holds no codes file (one line naming ``source.codes[i]``).
    """
    from pipeline.build.codes import codes_id, find_codes

    refs: list[CodesRef] = []
    for i, raw in enumerate(paths):
        try:
            found = find_codes(raw)
        except UserError as err:
            raise UserError(f"{source}: source.codes[{i}]: {err.message}") from None
        refs += [CodesRef(str(path), file_sha256(path), codes_id(path)) for path in found]
    return refs


class CodesFileSettings(StageSettings):
    """Settings of `CodesFileStage` (none: the file is the avatar)."""


class CodesFileStage(Stage):
    """Read an avatar's codes and β from a codes file (``ganhead sample`` / ``ganhead fit`` output)."""

    name = "read_codes"
    version = 1
    Settings = CodesFileSettings
    inputs = (AVATAR,)
    outputs = ("codes",)

    @classmethod
    def avatar_inputs(cls, config: Any, source: str = "config") -> list[CodesRef]:
        """One avatar per codes file of ``source.codes`` (`find_codes_files`)."""
        return find_codes_files(config.source.codes, source)

    def run(self, inputs: Mapping[str, Artifact], settings: CodesFileSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.build.codes import latent_hash, read_codes
        from pipeline.stages._artifacts import save_codes

        ref = ctx.avatar.scan_ref
        if ref is None:
            raise StageFailed(f"avatar {ctx.avatar.id}: no codes file (source.mode codes lists them in source.codes)")
        path = Path(ref.mesh)
        if file_sha256(path) != ref.sha256:
            raise StageFailed(f"{path}: changed since the run started")
        try:
            codes = read_codes(path, ctx.avatar.id)
        except UserError as err:
            raise StageFailed(err.message) from err
        trained = ctx.resource("ganhead")
        dims = trained.code_stats.dims()
        for name, dim in zip(("z_shape", "z_detail", "z_color"), dims, strict=True):
            if getattr(codes, name).shape != (dim,):
                raise StageFailed(
                    f"{path}: {name}: expected {dim} values for this checkpoint, got {getattr(codes, name).shape[0]}"
                )
        info = {k: v for k, v in codes.info.items() if isinstance(v, str | int | float | bool)}
        facts = {
            "source": "codes",
            "file": path.name,
            "sha256": ref.sha256,
            "info": info,
            "latent_hash": latent_hash(codes),
        }
        save_codes(ctx.output_dir("codes"), codes, {}, facts)
        return {"codes": facts}
