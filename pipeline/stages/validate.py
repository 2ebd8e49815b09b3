"""``validate``: run ganhead's rules and OpenUSD's validators on the exported files.

Any error-severity issue stops the avatar here (pyblish's rule: nothing downstream of a failed
validation runs); the issue identifiers go to the manifest. The verdict is cached like any
result, so an unchanged failing avatar is not validated again on the next run.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from pydantic import Field

from pipeline.runner.stage import Artifact, Stage, StageContext, StageFailed, StageSettings

MAX_LISTED = 5  # issue ids named in the one-line error (all of them go to the manifest)


class ValidateSettings(StageSettings):
    """Validation of every exported asset (a failure stops that avatar's later stages)."""

    suite: str | None = Field(
        None,
        description="Comma-separated rule keywords as for `ganhead validate --suite` (e.g. ci); empty: every rule.",
    )
    usd_checks: bool = Field(True, description="Also run OpenUSD's own validators (the usdchecker equivalent).")


class ValidateStage(Stage):
    """Validate the exported USD and glTF files; any error stops this avatar."""

    name = "validate"
    version = 4
    Settings = ValidateSettings
    section = "validate"
    inputs = ("files",)
    outputs = ("report",)

    def run(self, inputs: Mapping[str, Artifact], settings: ValidateSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.validation import Severity, validate_paths

        files = inputs["files"]
        folder = files.path
        glbs = files.meta.get("glb_lods") or ([files.meta["glb"]] if files.meta.get("glb") else [])
        paths = [folder / rel for rel in [files.meta.get("usd"), *glbs] if rel]
        # the files were written by this run's exporters: checked in this process, no child needed
        report = validate_paths(paths, suite=settings.suite, pxr_checks=settings.usd_checks, limits=None)
        prefix = str(folder) + "/"
        issues = [
            {**issue.to_dict(), "file": issue.site[0].replace(prefix, ""), "message": issue.message.replace(prefix, "")}
            for issue in report.issues
        ]
        errors = sorted({i["identifier"] for i in issues if i["severity"] == Severity.ERROR.value})
        warnings = sorted({i["identifier"] for i in issues if i["severity"] == Severity.WARNING.value})
        out = ctx.output_dir("report")
        text = json.dumps({"passed": report.passed, "issues": issues}, indent=1, sort_keys=True)
        (out / "validation.json").write_text(text + "\n", encoding="utf-8")
        if not report.passed:
            listed = ", ".join(errors[:MAX_LISTED]) + (
                f" and {len(errors) - MAX_LISTED} more" if len(errors) > MAX_LISTED else ""
            )
            raise StageFailed(f"validation failed: {listed}", issues=errors)
        return {
            "report": {
                "passed": True,
                "files": [p.name for p in paths],
                "rules": sum(len(a.results) for a in report.assets),
                "warnings": warnings,
            }
        }
