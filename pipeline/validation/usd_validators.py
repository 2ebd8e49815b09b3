"""The usdchecker equivalent: OpenUSD's own validators (``pxr.UsdValidation``) run beside our rules.

usd-core ships no ``usdchecker`` binary. Its ``--useNewValidationFramework`` mode takes every
registered validator, drops the ``UsdzValidators`` ones unless the asset is a package and drops
``RootPackageValidator`` (``UsdzPackageValidator`` covers the root package too); this module does
the same and maps each ``ValidationError`` to an `Issue` whose identifier is pxr's own
(``<validator>.<ErrorName>``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from pxr import Usd, UsdValidation

from pipeline.validation.context import UsdAsset
from pipeline.validation.issue import Issue, Severity

USDZ_KEYWORD = "UsdzValidators"
ROOT_PACKAGE_VALIDATOR = "usdUtilsValidators:RootPackageValidator"
KEYWORDS = frozenset({"usd", "usdchecker", "ci"})
_SEVERITY = {
    UsdValidation.ValidationErrorType.Error: Severity.ERROR,
    UsdValidation.ValidationErrorType.Warn: Severity.WARNING,
    UsdValidation.ValidationErrorType.Info: Severity.INFO,
}


@dataclass(frozen=True)
class PxrValidator:
    """One OpenUSD validator as the report lists it.

    Attributes:
        name: the validator's name, e.g. ``usdGeomValidators:StageMetadataChecker``.
        doc: its documentation string.
        keywords: its OpenUSD keywords plus ``usd``, ``usdchecker`` and ``ci``.
    """

    name: str
    doc: str
    keywords: frozenset[str]

    def in_suite(self, suite: frozenset[str] | None) -> bool:
        """True when ``suite`` is None or names ``usd``, ``usdchecker``, ``ci`` or one of its keywords."""
        return suite is None or bool(self.keywords & suite)


@lru_cache(maxsize=2)
def _validators(package: bool) -> tuple[tuple[PxrValidator, ...], UsdValidation.ValidationContext]:
    registry = UsdValidation.ValidationRegistry()
    chosen = []
    for meta in registry.GetAllValidatorMetadata():
        if meta.isSuite or meta.name == ROOT_PACKAGE_VALIDATOR:
            continue
        keywords = {str(k) for k in meta.GetKeywords()}
        if USDZ_KEYWORD in keywords and not package:
            continue
        chosen.append(meta)
    chosen.sort(key=lambda m: m.name)
    validators = registry.GetOrLoadValidatorsByName([m.name for m in chosen])
    infos = tuple(
        PxrValidator(m.name, " ".join(str(m.doc).split()), KEYWORDS | {str(k).lower() for k in m.GetKeywords()})
        for m in chosen
    )
    return infos, UsdValidation.ValidationContext(validators)


def pxr_validators(package: bool) -> tuple[PxrValidator, ...]:
    """The validators run on a plain USD file (``package=False``) or a ``.usdz`` (``True``)."""
    return _validators(package)[0]


def _site(asset: UsdAsset, error: UsdValidation.ValidationError) -> tuple[str, str]:
    for site in error.GetSites():
        if site.IsPrim():
            return asset.site(site.GetPrim())
        if site.IsProperty():
            prop = site.GetProperty()
            prim_site = asset.site(prop.GetPrim())[1]
            return (asset.display, f"{prim_site}.{prop.GetName()}")
    return asset.site(None)


def run_pxr_validators(asset: UsdAsset, package: bool) -> dict[str, list[Issue]]:
    """Run OpenUSD's validators on ``asset.stage`` as currently composed.

    Args:
        asset: an opened USD asset (the current ``LOD`` variant selection is what gets checked).
        package: include the usdz validators.

    Returns:
        validator name → its issues (an empty list for every validator that found nothing).
    """
    infos, context = _validators(package)
    out: dict[str, list[Issue]] = {v.name: [] for v in infos}
    stage: Usd.Stage = asset.stage
    for error in context.Validate(stage):
        if error.HasNoError():
            continue
        validator = error.GetValidator()
        name = validator.GetMetadata().name if validator is not None else "usdValidation:Unknown"
        severity = _SEVERITY.get(error.GetType(), Severity.INFO)
        message = " ".join(str(error.GetMessage()).split())
        out.setdefault(name, []).append(Issue(str(error.GetIdentifier()), severity, _site(asset, error), message))
    return out
