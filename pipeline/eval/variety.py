"""Variety of sampled avatars against the training data: hair families and skin tones.

Each sample is matched to its nearest training scan by code: the shape code z_shape (whitened by
the table's per-dimension std) for the hair family, the colour code z_color for the skin tone.
The training dataset's ``synth.json`` (written by ``ganhead data synth``) names each scan's hair
family and skin colour. Reported: how many samples fall to each family (every family of the data
should appear, bald included), and the span of the matched skin tones' luminance against the
data's own span (1 = the samples reach the data's darkest and lightest skin).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import UserError


def training_facts(dataset: str | Path) -> dict[str, dict[str, Any]]:
    """scan id → ``{"hair": family, "skin": [r, g, b]}`` from a synthetic dataset's ``synth.json``.

    Raises:
        UserError: the file is missing or not a synth manifest.
    """
    path = Path(dataset) / "synth.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return {
            str(s["id"]): {"hair": str(s["hair"]["family"]), "skin": [float(c) for c in s["skin"]]}
            for s in doc["scans"]
        }
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise UserError(f"{path}: expected the synth.json of `ganhead data synth` ({type(err).__name__})") from None


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def variety_report(
    model: Any, scan_ids: tuple[str, ...], sample_codes: Any, facts: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """Hair families and skin-tone span of ``sample_codes`` (`LatentCodes`, B rows) by nearest training code.

    Args:
        model: the `GANHead` (its code tables are the training codes, row i = ``scan_ids[i]``).
        scan_ids: the training scan of each row.
        sample_codes: the sampled codes.
        facts: `training_facts` of the training dataset.
    """
    rows = [i for i, sid in enumerate(scan_ids) if sid in facts]
    if not rows:
        raise UserError("--dataset: none of the checkpoint's training scans is listed in its synth.json")

    def nearest(table: str) -> np.ndarray:
        train = getattr(model, table).weight.detach().cpu().numpy()[rows].astype(np.float64)
        std = np.maximum(train.std(axis=0), 1e-8)
        drawn = getattr(sample_codes, table).detach().cpu().numpy().astype(np.float64)
        d = (((drawn[:, None, :] - train[None]) / std) ** 2).sum(axis=2)
        return np.asarray(rows)[np.argmin(d, axis=1)]

    by_shape, by_colour = nearest("z_shape"), nearest("z_color")
    families = sorted({facts[scan_ids[i]]["hair"] for i in rows})
    sample_families = [facts[scan_ids[i]]["hair"] for i in by_shape]
    counts = {f: sample_families.count(f) for f in families}
    data_lum = _luminance([facts[scan_ids[i]]["skin"] for i in rows])
    sample_lum = _luminance([facts[scan_ids[i]]["skin"] for i in by_colour])
    span = float(data_lum.max() - data_lum.min()) or 1.0
    return {
        "samples": len(sample_families),
        "hair_families": counts,
        "hair_families_missing": [f for f, n in counts.items() if n == 0],
        "hair_passed": all(n > 0 for n in counts.values()),
        "skin_luminance": {
            "data": [round(float(data_lum.min()), 4), round(float(data_lum.max()), 4)],
            "samples": [round(float(sample_lum.min()), 4), round(float(sample_lum.max()), 4)],
            "span_ratio": round(float(sample_lum.max() - sample_lum.min()) / span, 3),
        },
        "nearest": [
            {"shape": scan_ids[a], "hair": facts[scan_ids[a]]["hair"], "colour": scan_ids[b]}
            for a, b in zip(by_shape, by_colour, strict=True)
        ],
    }
