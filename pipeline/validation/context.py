"""What rules look at: one opened USD file (`UsdAsset`) or one parsed GLB (`GlbAsset`).

The runner builds these; rules only read them. `UsdAsset.issue` builds an `Issue` whose site names
the file as the user gave it and the prim path, with the ``LOD`` variant selection spelled in the
path (``/toy{LOD=lod1}Geom/Head``) for prims that come from inside a variant.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.validation.issue import Issue, Severity

if TYPE_CHECKING:
    from pxr import Usd

    from pipeline.validation.glb import Glb

LOD_VARIANT_SET = "LOD"


@dataclass(frozen=True)
class Diagnostic:
    """One Tf diagnostic (warning, error or status) captured while USD worked.

    Attributes:
        kind: ``warning``, ``error`` or ``status``.
        message: the diagnostic's commentary.
        source: the C++ function that raised it.
    """

    kind: str
    message: str
    source: str


@contextmanager
def capture_diagnostics(into: list[Diagnostic]) -> Iterator[None]:
    """Collect every Tf diagnostic raised inside the block into ``into`` (nothing reaches stderr)."""
    from pxr import UsdUtils

    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        yield
    finally:
        for d in delegate.TakeUncoalescedDiagnostics():
            code = str(d.diagnosticCodeString).upper()
            kind = "error" if "ERROR" in code else "warning" if "WARNING" in code else "status"
            into.append(Diagnostic(kind, str(d.commentary).strip(), str(d.sourceFunction)))
        del delegate


@dataclass(frozen=True)
class ValidationOptions:
    """Run-wide settings rules may read.

    Attributes:
        budgets: LOD name → maximum triangle count, from ``--budget``; overrides the asset's own
            ``ganhead:lodFaceBudgets`` for the LODs it names.
        search_paths: folders besides the asset's own that its references may point into.
        max_texture_side: the largest width or height a texture may declare, pixels.
        max_texture_pixels: the most pixels (width × height) a texture may declare.
    """

    budgets: dict[str, int] = field(default_factory=dict)
    search_paths: tuple[Path, ...] = ()
    max_texture_side: int = 16384
    max_texture_pixels: int = 8192 * 8192


def _site_path(prim: Usd.Prim, variant: str | None) -> str:
    path = prim.GetPath()
    if variant is None or path.IsAbsoluteRootPath():
        return str(path)
    inside = [spec.path for spec in prim.GetPrimStack() if spec.path.ContainsPrimVariantSelection()]
    if not inside or len(inside) < len(prim.GetPrimStack()):
        return str(path)  # (also) authored outside any variant: the plain path names it
    return str(inside[0])


@dataclass
class UsdAsset:
    """One USD file under validation, with the ``LOD`` variant currently selected.

    Attributes:
        path: the file on disk.
        display: the file as the user named it (used in issue sites).
        stage: the opened stage, or None when it failed to open.
        open_error: why the stage did not open, or None.
        diagnostics: Tf diagnostics raised while opening the stage and selecting this variant.
        variant: the ``LOD`` variant selected now, or None when the asset has no such set.
        options: run-wide settings.
        references: refused references found before the stage was opened
            (`pipeline.validation.references.RefProblem`).
        file_checks: answers of checks that depend only on a file's bytes, keyed by the check and
            the file's identity (path, size, mtime), so every LOD variant and material naming the
            same texture decodes it once.
    """

    path: Path
    display: str
    stage: Usd.Stage | None = None
    open_error: str | None = None
    diagnostics: list[Diagnostic] = field(default_factory=list)
    variant: str | None = None
    options: ValidationOptions = field(default_factory=ValidationOptions)
    references: list = field(default_factory=list)
    file_checks: dict[tuple, str | None] = field(default_factory=dict)

    def root(self) -> Usd.Prim | None:
        """The default prim, or None when it is missing or invalid."""
        if self.stage is None:
            return None
        prim = self.stage.GetDefaultPrim()
        return prim if prim and prim.IsValid() else None

    def site(self, where: Usd.Prim | str | None) -> tuple[str, str]:
        """``(file, prim_path)`` for a prim (variant-qualified when it lives in one), a path or None."""
        if where is None:
            return (self.display, "")
        if isinstance(where, str):
            return (self.display, where)
        return (self.display, _site_path(where, self.variant))

    def issue(
        self,
        rule: str,
        error: str,
        where: Usd.Prim | str | None,
        message: str,
        severity: Severity = Severity.ERROR,
    ) -> Issue:
        """An `Issue` with identifier ``<rule>.<error>`` at ``where``."""
        return Issue(f"{rule}.{error}", severity, self.site(where), message)


@dataclass
class GlbAsset:
    """One ``.glb`` file under validation.

    Attributes:
        path: the file on disk.
        display: the file as the user named it.
        glb: the parsed container, or None when it failed to parse.
        parse_error: ``(ErrorName, message)`` when parsing failed.
    """

    path: Path
    display: str
    glb: Glb | None = None
    parse_error: tuple[str, str] | None = None

    def issue(self, rule: str, error: str, where: str, message: str, severity: Severity = Severity.ERROR) -> Issue:
        """An `Issue` with identifier ``<rule>.<error>``; ``where`` is a JSON pointer such as ``/skins/0``."""
        return Issue(f"{rule}.{error}", severity, (self.display, where), message)
