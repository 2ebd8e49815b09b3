"""What a validation rule reports: `Issue` and its `Severity`."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Severity(StrEnum):
    """How bad an issue is. Only ``ERROR`` fails validation; warnings and infos are reported."""

    ERROR = "error"
    WARNING = "warning"
    INFO = "info"


@dataclass(frozen=True)
class Issue:
    """One problem found in one asset.

    Attributes:
        identifier: ``<rule name>.<ErrorName>``, e.g. ``ganhead:SkelRootPresent.NotSkelRoot`` or
            ``usdGeomValidators:StageMetadataChecker.MissingUpAxisMetadata``; stable, greppable.
        severity: `Severity.ERROR` fails the asset.
        site: ``(file, prim_path)``: the file as given to the validator and the prim (or property)
            path inside it; inside a variant the path names the selection, e.g.
            ``/toy{LOD=lod1}Geom/Head``; ``""`` when the issue concerns the whole file.
        message: one line a user can act on: what is wrong, where and what was expected.
    """

    identifier: str
    severity: Severity
    site: tuple[str, str]
    message: str

    @property
    def rule(self) -> str:
        """The rule name part of `identifier` (everything before the last dot)."""
        return self.identifier.rsplit(".", 1)[0]

    @property
    def error_name(self) -> str:
        """The error part of `identifier` (after the last dot), e.g. ``NotSkelRoot``."""
        return self.identifier.rsplit(".", 1)[-1]

    def to_dict(self) -> dict[str, str]:
        """JSON-ready form: identifier, severity, file, prim_path, message."""
        return {
            "identifier": self.identifier,
            "severity": self.severity.value,
            "file": self.site[0],
            "prim_path": self.site[1],
            "message": self.message,
        }

    def one_line(self) -> str:
        """``severity identifier file:prim_path: message`` for logs and JUnit failure bodies."""
        where = f"{self.site[0]}:{self.site[1]}" if self.site[1] else self.site[0]
        return f"{self.severity.value} {self.identifier} {where}: {self.message}"
