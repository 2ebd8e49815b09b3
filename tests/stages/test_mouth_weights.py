"""``rig.mouth_weights: template``: near the template's lips the exported skin weights are the head model's own."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.rig import MOUTH_REACH_M, blend_template_weights, mouth_template_skin

JAW = 2


@pytest.fixture(scope="module")
def head():
    from pipeline.model.head_model import load_head_model

    return load_head_model()


@pytest.fixture(scope="module")
def template(head):
    """The head model in GANHead's canonical pose (jaw open 0.2 rad), β = 0, metres."""
    from pipeline.eval.generate_eval import template_regions

    return template_regions(head).vertices


def _outward(head, vertices: np.ndarray, index: int, mm: float) -> np.ndarray:
    from pipeline.geometry.attributes import vertex_normals

    normal = vertex_normals(vertices, head.faces)[index].astype(np.float64)
    return vertices[index] + normal / np.linalg.norm(normal) * mm * 1e-3


def test_blurred_lips_get_the_template_weights_and_the_rest_keeps_its_own(head, template):
    """C's lips half on the jaw: the upper lip goes to the head, the lower lip to the jaw; elsewhere unchanged."""
    skin = mouth_template_skin(template, head.faces, head.weights, head.landmarks)
    assert skin is not None
    lm = head.landmarks
    points = np.stack(
        [
            _outward(head, template, lm["upper_lip"], 2.0),
            _outward(head, template, lm["lower_lip"], 2.0),
            _outward(head, template, lm["lower_lip"], 1e3 * MOUTH_REACH_M[1] + 5.0),  # a beard 15 mm out
            _outward(head, template, lm["head_top"], 1.0),
            _outward(head, template, lm["left_eye_outer"], 1.0),
        ]
    )
    blurred = np.tile([0.0, 0.5, 0.5, 0.0, 0.0], (len(points), 1))
    weights, alpha = blend_template_weights(points, blurred, skin)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)
    assert weights[0, JAW] < 0.05 and weights[0, 1] > 0.95  # upper lip: the head
    assert abs(weights[1, JAW] - head.weights[lm["lower_lip"], JAW]) < 0.05 and weights[1, JAW] > 0.8  # the jaw
    np.testing.assert_array_equal(weights[2:], blurred[2:])  # far from the skin, far from the mouth
    assert alpha[0] == pytest.approx(1.0) and alpha[1] == pytest.approx(1.0) and not alpha[2:].any()
    missing = {k: v for k, v in head.landmarks.items() if k != "lower_lip"}
    assert mouth_template_skin(template, head.faces, head.weights, missing) is None


def test_the_rig_step_blends_at_the_avatars_lips_in_the_model_frame(head):
    """`lod_bases` with the avatar's `mouth_skin`: an untrained C's weights at the lips become the template's."""
    from pipeline.build.fields import ganhead_fields
    from pipeline.model.ganhead import GANHead
    from pipeline.stages._rigging import lod_bases, mouth_skin

    model = GANHead.from_preset("anchored", 1, head_model=head)
    k = model.preset
    fields = ganhead_fields(model, np.zeros(k.dim_shape), np.zeros(k.dim_detail), np.zeros(k.dim_color))
    lm = head.landmarks
    ids = [lm["upper_lip"], lm["lower_lip"], lm["head_top"]]
    points = np.asarray(fields.flame_vertices, np.float64)[ids]  # the template itself, model frame
    _, learned = lod_bases(fields, points, 4096)
    _, blended = lod_bases(fields, points, 4096, mouth=mouth_skin(fields, head))
    np.testing.assert_allclose(blended.weights[:2], head.weights[ids[:2]], atol=1e-6)
    np.testing.assert_array_equal(blended.weights[2], learned.weights[2])  # the crown keeps C's
    assert np.abs(learned.weights[:2] - head.weights[ids[:2]]).max() > 0.05  # the test is not trivial
    np.testing.assert_array_equal(blended.expression, learned.expression)
    np.testing.assert_array_equal(blended.pose, learned.pose)
