"""eval generate's variety: samples matched to training scans by code report hair families and skin tones."""

from __future__ import annotations

import json

import pytest
import torch

from pipeline.errors import UserError
from pipeline.eval.variety import training_facts, variety_report
from pipeline.model.ganhead import GANHead, LatentCodes
from pipeline.model.tiny_head import tiny_head_model


def test_samples_take_the_hair_and_skin_of_their_nearest_training_scans(tmp_path):
    model = GANHead.from_preset("small", 3, head_model=tiny_head_model())
    with torch.no_grad():
        model.z_shape.weight.copy_(torch.eye(3, model.preset.dim_shape) * 3.0)
        model.z_color.weight.copy_(torch.eye(3, model.preset.dim_color) * 3.0)
    scans = [
        {"id": "a", "hair": {"family": "bald"}, "skin": [0.2, 0.1, 0.1]},
        {"id": "b", "hair": {"family": "long"}, "skin": [0.8, 0.7, 0.6]},
        {"id": "c", "hair": {"family": "bun"}, "skin": [0.5, 0.4, 0.3]},
    ]
    (tmp_path / "synth.json").write_text(json.dumps({"scans": scans}))
    facts = training_facts(tmp_path)
    drawn = LatentCodes(
        model.z_shape.weight[[0, 1, 1]].clone(),
        torch.zeros(3, model.preset.dim_detail),
        model.z_color.weight[[0, 1, 1]].clone(),
    )
    report = variety_report(model, ("a", "b", "c"), drawn, facts)
    assert report["hair_families"] == {"bald": 1, "bun": 0, "long": 2}
    assert report["hair_families_missing"] == ["bun"] and not report["hair_passed"]
    assert report["skin_luminance"]["span_ratio"] == pytest.approx(1.0)  # darkest and lightest skin both drawn
    with pytest.raises(UserError, match="synth.json"):
        training_facts(tmp_path / "nowhere")
