"""Fine-tune C (skinning weights W, pose bases P, expression bases E) on canonical-space pseudo-GT after stage 1.

The reference teaches C its FLAME pseudo-GT only at the scans' correspondences, found by Broyden
through C itself, and C also gets the occupancy loss's implicit gradients. Over a few thousand
CPU steps those gradients swamp the pseudo-GT. C then moves the shoulders and hair with the
expressions, and its E has a relative error above 1 on the face. This step trains C alone, in
the neutral canonical space where its targets are known without any root finding. The
generator, G, D and the codes stay as stage 1 left them.

Samples per step, in the model frame:

- every vertex of the neutral canonical template v_c(0) (canonical pose, β = 0), which targets
  its own W, P, E;
- ``shell_points`` points offset along the template's normals by U(−inner, outer) × GANHead's
  pseudo-GT radius (0.316 reference units, 5.3 cm): hair, ears, the mouth cavity;
- ``box_points`` points uniform in the generator's [−1, 1]³: the shoulders and the hair volume,
  which the reference leaves unsupervised.

Each off-surface point targets the W, P, E of its nearest template vertex, GANHead's own
pseudo-GT rule. The objective is the reference's FlameLoss sum,
``100 ΣSE(E) + 100 ΣSE(P) + 0.2 ΣSE(W)``, averaged over the samples. Adam runs with stage 1's lr
and gradient clip. Every draw comes from a generator seeded by ``seed``, so a rerun gives the
same parameters on the same machine and thread count.

Output: ``OUT/last.safetensors``, a stage-1 checkpoint that stage 2 starts from (``--init``), plus
``losses.csv``, ``losses.png`` and ``config.json``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.atomic import atomic_write_text
from pipeline.errors import UserError
from pipeline.geometry.attributes import vertex_normals
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import HeadModel, load_head_model
from pipeline.training.checkpoint import head_model_digest, load_checkpoint, model_from_checkpoint, save_checkpoint
from pipeline.training.curves import plot_curves, write_csv
from pipeline.training.losses import Stage1Weights, _bases_error, _canonical_flame, pseudo_ground_truth
from pipeline.training.trainer import set_trainable

PSEUDO_GT_RADIUS_REFERENCE = 0.316  # GANHead's FlameLoss radius, reference units (FLAME ×6)
REFINE_DIR = "stage1_bases"


@dataclass(frozen=True)
class BasesRefineConfig:
    """Settings of one refinement.

    Attributes:
        steps: optimiser steps.
        seed: seed of every draw.
        lr: Adam learning rate (stage 1's).
        grad_clip: max global gradient norm (stage 1's).
        shell_points: points near the template surface per step.
        box_points: points uniform in [−1, 1]³ per step.
        inner: the shell reaches this many radii inside the surface.
        outer: the shell reaches this many radii outside the surface.
    """

    steps: int = 1000
    seed: int = 42
    lr: float = 1e-3
    grad_clip: float = 0.1
    shell_points: int = 4000
    box_points: int = 2000
    inner: float = 0.5
    outer: float = 2.0

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise UserError(f"--refine-bases {self.steps}: expected ≥ 1 steps")


@dataclass
class RefineResult:
    """What `refine_bases` did: the checkpoint written, the logged rows, wall seconds."""

    checkpoint: Path
    rows: list[dict[str, float]]
    seconds: float


class CanonicalTargets:
    """The neutral canonical template (model frame) with its normals and per-vertex W, P, E."""

    def __init__(self, model: GANHead, head: HeadModel) -> None:
        from scipy.spatial import cKDTree

        with torch.no_grad():
            self.vertices = _canonical_flame(model, torch.zeros(1, 100))[0][0]
        v = self.vertices.numpy().astype(np.float64)
        self.normals = torch.from_numpy(vertex_normals(v, np.asarray(head.faces)).astype(np.float32))
        self.tree = cKDTree(v)
        self.weights, self.pose_dirs, self.expr_dirs = pseudo_ground_truth(model, torch.arange(len(v)))
        self.radius = PSEUDO_GT_RADIUS_REFERENCE / 6.0 * model.frame.scale

    def draw(self, config: BasesRefineConfig, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """One step's samples: (N, 3) neutral points, model frame, and (N,) int64 target vertices."""
        n_v = len(self.vertices)
        pick = torch.randint(0, n_v, (config.shell_points,), generator=generator)
        offset = torch.rand(config.shell_points, generator=generator) * (config.inner + config.outer) - config.inner
        shell = self.vertices[pick] + self.normals[pick] * (offset * self.radius)[:, None]
        box = torch.rand(config.box_points, 3, generator=generator) * 2.0 - 1.0
        off_surface = torch.cat([shell, box])
        _, nearest = self.tree.query(off_surface.numpy().astype(np.float64))
        points = torch.cat([self.vertices, off_surface])
        vertex = torch.cat([torch.arange(n_v), torch.from_numpy(np.asarray(nearest, np.int64))])
        return points, vertex

    def error(self, model: GANHead, points: torch.Tensor, vertex: torch.Tensor) -> torch.Tensor:
        """Mean FlameLoss sum of C at ``points`` against the W, P, E of ``vertex``."""
        bases = model.deformer.bases(points)
        targets = (self.weights[vertex], self.pose_dirs[vertex], self.expr_dirs[vertex])
        return _bases_error(bases, *targets, Stage1Weights()).mean()


def refine_bases(
    init: str | Path,
    out: str | Path,
    config: BasesRefineConfig = BasesRefineConfig(),
    *,
    head_model: HeadModel | None = None,
    progress: bool = True,
) -> RefineResult:
    """Fine-tune C of a stage-1 checkpoint and write the result as a new stage-1 checkpoint.

    Args:
        init: the stage-1 checkpoint (``RUN/stage1/last.safetensors``).
        out: the output folder (``RUN/stage1_bases``).
        config: the settings.
        head_model: the head model (metres); None = ``$FLAME_MODEL_PATH`` or the embedded one.
        progress: print a line every tenth of the steps (stderr).

    Returns:
        `RefineResult`.

    Raises:
        UserError: a missing or non-stage-1 checkpoint, or one of another head model.
    """
    start = time.perf_counter()
    init, out = Path(init), Path(out)
    if not init.is_file():
        raise UserError(f"{init}: stage-1 checkpoint not found; run `ganhead train --stage 1` first")
    ckpt = load_checkpoint(init)
    if ckpt.stage != 1:
        raise UserError(f"{init}: a stage-{ckpt.stage} checkpoint; the bases are refined after stage 1")
    head = head_model if head_model is not None else load_head_model()
    model = model_from_checkpoint(ckpt, head).train()
    params = set_trainable(model, [n for n, _ in model.named_parameters() if n.startswith("deformer.bases_net.")])
    targets = CanonicalTargets(model, head)
    optimizer = torch.optim.Adam(params, lr=config.lr)
    generator = torch.Generator().manual_seed(config.seed)
    rows: list[dict[str, float]] = []
    every = max(1, config.steps // 10)
    for step in range(config.steps):
        t0 = time.perf_counter()
        points, vertex = targets.draw(config, generator)
        loss = targets.error(model, points, vertex)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimizer.step()
        rows.append(
            {
                "step": step + 1,
                "loss": float(loss.detach()),
                "grad_norm": float(grad_norm),
                "seconds": time.perf_counter() - t0,
            }
        )
        if progress and ((step + 1) % every == 0 or step + 1 == config.steps):
            print(f"refine bases step {step + 1}/{config.steps} loss {rows[-1]['loss']:.4g}", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    settings = dataclasses.asdict(config)
    path = save_checkpoint(
        out / "last.safetensors",
        model,
        head_model_sha256=head_model_digest(head),
        stage=1,
        step=ckpt.step,
        scan_ids=list(ckpt.scan_ids),
        train_config=ckpt.train_config,
        extra={"provenance": {"init": str(init), "init_step": ckpt.step, "bases_refine": settings}},
    )
    write_csv(out / "losses.csv", rows)
    plot_curves(out / "losses.png", rows, title=f"GANHead C refinement on canonical pseudo-GT, {out}")
    record = {"init": str(init), "bases_refine": settings}
    atomic_write_text(out / "config.json", json.dumps(record, indent=2) + "\n")
    return RefineResult(checkpoint=path, rows=rows, seconds=time.perf_counter() - start)
