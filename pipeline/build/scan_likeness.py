"""A fitted avatar's surface and colours as fit mode delivers them (the extract stage and ``eval fit``).

After the canonical surface is extracted from the fitted codes and split into parts:

- ``fit.surface: scan`` lays its skin, hair and clothing onto the scan (`scan_wrap.wrap_to_scan`);
  ``model`` keeps the model's surface (the paper's);
- the model's colour and detail normals are read at the (moved) vertices;
- ``fit.albedo: scan`` replaces them by the scan's own where the scan is near
  (`scan_albedo.project_scan`: within 4 mm, or `WRAPPED_COLOR_M` for a wrapped surface, whose
  unseen parts, such as the bust below the scan's cut, then continue the scan's colours), except
  on the explicit eyeballs, whose sclera, iris and pupil the fields paint sharp (the scan's eyes
  lie a little off them and would smear); ``model`` keeps T and N (the paper's).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.build.fields import AvatarFields
from pipeline.build.scan_albedo import ScanSamples
from pipeline.geometry.extract import Surface

WRAPPED_COLOR_M = 0.03  # a wrapped surface takes the scan's colour this far from it (the rest: T's)


@dataclass(frozen=True)
class FittedPose:
    """The FLAME-layout parameters a scan was fitted with: (100,) β, (50,) ψ, (15,) θ."""

    betas: np.ndarray
    expression: np.ndarray
    pose: np.ndarray


@dataclass
class Likeness:
    """The delivered surface of a fitted avatar and its per-vertex attributes.

    Attributes:
        surface: the canonical surface (model frame), moved onto the scan when wrapped.
        model_color, model_normal: (V, 3) float32 T's colour in [0, 1] and N's unit detail normals
            at its vertices (canonical space).
        color, normal: what the asset bakes: the scan's where it took them, else the model's.
        facts: ``surface`` and ``albedo`` (``scan`` | ``model``), the wrap's report and the share
            of vertices that took the scan's colour.
    """

    surface: Surface
    model_color: np.ndarray
    model_normal: np.ndarray
    color: np.ndarray
    normal: np.ndarray
    facts: dict[str, Any]


def fitted_likeness(
    model: object,
    fit: FittedPose | None,
    surface: Surface,
    fields: AvatarFields,
    samples: ScanSamples | None,
    *,
    wrap: bool,
    albedo: bool,
) -> Likeness:
    """Wrap (optionally) and colour a fitted avatar's composed canonical surface (module docstring).

    Args:
        model: the `GANHead` the codes were fitted with (None with no ``samples``).
        fit: the fitted β, ψ, θ (None with no ``samples``).
        surface: the composed canonical surface (`pipeline.stages.extract.extract_canonical`).
        fields: the avatar's fields (its seated eyeballs hold the lids still).
        samples: the scan's samples in its own pose (metres); None leaves everything the model's.
        wrap: lay the surface onto the scan.
        albedo: take colours and detail normals from the scan.
    """
    from pipeline.build.scan_albedo import MAX_DISTANCE_M, project_scan
    from pipeline.build.scan_wrap import eyeball_vertices, wrap_to_scan

    facts: dict[str, Any] = {"surface": "model", "albedo": "model"}
    if samples is not None and fit is not None and wrap:
        surface, report = wrap_to_scan(
            model, fit.betas, fit.expression, fit.pose, surface, samples, list(fields.eyeballs)
        )
        facts.update(surface="scan", wrap=report.facts())
    model_color, model_normal = fields.surface(surface.points)
    color, normal = model_color, model_normal
    if samples is not None and fit is not None and albedo:
        reach = WRAPPED_COLOR_M if facts["surface"] == "scan" else MAX_DISTANCE_M
        color, normal, share = project_scan(
            model, fit.betas, fit.expression, fit.pose, surface.points, model_color, model_normal, samples, reach
        )
        eyes = eyeball_vertices(surface)  # painted sharp by the fields; the scan's eyes would smear them
        color[eyes], normal[eyes] = np.asarray(model_color)[eyes], np.asarray(model_normal)[eyes]
        facts.update(albedo="scan", scan_albedo_fraction=round(share, 4))
    return Likeness(
        surface=dataclasses.replace(surface),
        model_color=np.asarray(model_color, np.float32),
        model_normal=np.asarray(model_normal, np.float32),
        color=np.asarray(color, np.float32),
        normal=np.asarray(normal, np.float32),
        facts=facts,
    )
