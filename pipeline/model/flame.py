"""FLAME-compatible linear blend skinning in torch: batched and differentiable.

Implements FLAME's forward model exactly (docs/model.md §4.5):
shape and expression blendshapes, joint regression J(β, ψ), Rodrigues, the 36-d pose feature
(R − I of the 4 non-root joints), pose correctives, the kinematic chain and skinning. Works for
any vertex count. Geometry in metres, Y up, face towards +Z (the head model's frame).

Parameters: θ (B, 15) axis-angle radians for [root, neck, jaw, left_eye, right_eye];
β (B, ≤100) identity; ψ (B, ≤50) expression. Like GANHead, the layer uses shapedirs columns
``[:n_shape] ++ [300:300 + n_expression]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from pipeline.model.head_model import N_IDENTITY_TOTAL, HeadModel

JOINT_NAMES = ("root", "neck", "jaw", "left_eye", "right_eye")
POSE_DIM = 15
CANONICAL_JAW = 0.2  # radians about x: GANHead's canonical pose opens the jaw slightly


def batch_rodrigues(rotvec: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Axis-angle (N, 3) radians → rotation matrices (N, 3, 3), column-vector convention."""
    angle = torch.linalg.norm(rotvec + eps, dim=1, keepdim=True)
    axis = rotvec / angle
    cos = torch.cos(angle)[:, :, None]
    sin = torch.sin(angle)[:, :, None]
    rx, ry, rz = axis[:, 0], axis[:, 1], axis[:, 2]
    zeros = torch.zeros_like(rx)
    skew = torch.stack([zeros, -rz, ry, rz, zeros, -rx, -ry, rx, zeros], dim=1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)[None]
    return eye + sin * skew + (1 - cos) * torch.bmm(skew, skew)


def pose_feature(rotations: torch.Tensor) -> torch.Tensor:
    """(B, 5, 3, 3) joint rotations → (B, 36) FLAME pose feature: flatten(R_j − I), j = 1..4."""
    eye = torch.eye(3, dtype=rotations.dtype, device=rotations.device)
    return (rotations[:, 1:] - eye).reshape(rotations.shape[0], -1)


def batch_rigid_transform(
    rotations: torch.Tensor, joints: torch.Tensor, parents: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the kinematic chain.

    Args:
        rotations: (B, J, 3, 3) local joint rotations.
        joints: (B, J, 3) rest joint positions, metres.
        parents: (J,) int64 parent index, -1 for the root (parents precede children).

    Returns:
        posed_joints (B, J, 3) and the rest-to-posed transforms A (B, J, 4, 4), column-vector.
    """
    batch, n_joints = joints.shape[:2]
    rel = joints.clone()
    rel[:, 1:] = joints[:, 1:] - joints[:, parents[1:]]
    local = torch.zeros(batch, n_joints, 4, 4, dtype=joints.dtype, device=joints.device)
    local[:, :, :3, :3] = rotations
    local[:, :, :3, 3] = rel
    local[:, :, 3, 3] = 1.0
    chain = [local[:, 0]]
    for j in range(1, n_joints):
        chain.append(torch.matmul(chain[int(parents[j])], local[:, j]))
    world = torch.stack(chain, dim=1)
    posed_joints = world[:, :, :3, 3]
    rest_h = torch.cat([joints, torch.zeros_like(joints[..., :1])], dim=-1)
    correction = torch.matmul(world, rest_h[..., None])[..., 0]
    transforms = world.clone()
    transforms[:, :, :, 3] = world[:, :, :, 3] - correction
    return posed_joints, transforms


@dataclass
class FlameOutput:
    """Result of `FlameLayer.forward`.

    Attributes:
        vertices: (B, V, 3) posed vertices, metres.
        joints: (B, 5, 3) posed joint positions.
        transforms: (B, 5, 4, 4) rest-to-posed joint transforms A.
        pose_feature: (B, 36) R − I of the 4 non-root joints.
        shaped: (B, V, 3) vertices with shape and expression applied, before posing.
        rest_joints: (B, 5, 3) joints regressed from ``shaped``.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    transforms: torch.Tensor
    pose_feature: torch.Tensor
    shaped: torch.Tensor
    rest_joints: torch.Tensor


class FlameLayer(nn.Module):
    """FLAME's forward model over a `HeadModel`, as a torch module with buffers."""

    def __init__(self, model: HeadModel, n_shape: int = 100, n_expression: int = 50) -> None:
        super().__init__()
        self.n_shape = n_shape
        self.n_expression = n_expression
        dirs = torch.cat(
            [
                torch.from_numpy(model.shapedirs[:, :, :n_shape]),
                torch.from_numpy(model.shapedirs[:, :, N_IDENTITY_TOTAL : N_IDENTITY_TOTAL + n_expression]),
            ],
            dim=2,
        )
        self.register_buffer("v_template", torch.from_numpy(model.v_template.copy()))
        self.register_buffer("shapedirs", dirs)
        n_v = model.v_template.shape[0]
        self.register_buffer("posedirs", torch.from_numpy(model.posedirs).reshape(n_v * 3, -1).T.contiguous())
        self.register_buffer("j_regressor", torch.from_numpy(model.j_regressor.copy()))
        self.register_buffer("weights", torch.from_numpy(model.weights.copy()))
        self.register_buffer("parents", torch.from_numpy(model.parents.astype("int64")))
        self.register_buffer("faces", torch.from_numpy(model.faces.astype("int64")))

    @property
    def n_vertices(self) -> int:
        return int(self.v_template.shape[0])

    def _pad(self, x: torch.Tensor | None, n: int, batch: int) -> torch.Tensor:
        out = torch.zeros(batch, n, dtype=self.v_template.dtype, device=self.v_template.device)
        if x is not None:
            k = min(n, x.shape[1])
            out[:, :k] = x[:, :k]
        return out

    def forward(
        self,
        betas: torch.Tensor | None = None,
        expression: torch.Tensor | None = None,
        pose: torch.Tensor | None = None,
    ) -> FlameOutput:
        """Pose the head.

        Args:
            betas: (B, ≤n_shape) identity coefficients (missing ones are 0).
            expression: (B, ≤n_expression) expression coefficients.
            pose: (B, 15) axis-angle radians, joints [root, neck, jaw, left_eye, right_eye].
        """
        batch = next((t.shape[0] for t in (betas, expression, pose) if t is not None), 1)
        coeffs = torch.cat(
            [self._pad(betas, self.n_shape, batch), self._pad(expression, self.n_expression, batch)], dim=1
        )
        pose = self._pad(pose, POSE_DIM, batch)
        shaped = self.v_template[None] + torch.einsum("bl,vkl->bvk", coeffs, self.shapedirs)
        rest_joints = torch.einsum("jv,bvk->bjk", self.j_regressor, shaped)
        rotations = batch_rodrigues(pose.reshape(-1, 3)).reshape(batch, -1, 3, 3)
        feature = pose_feature(rotations)
        posed = shaped + torch.matmul(feature, self.posedirs).reshape(batch, -1, 3)
        joints, transforms = batch_rigid_transform(rotations, rest_joints, self.parents)
        blended = torch.einsum("vj,bjmn->bvmn", self.weights, transforms)
        homo = torch.cat([posed, torch.ones_like(posed[..., :1])], dim=-1)
        vertices = torch.matmul(blended, homo[..., None])[..., :3, 0]
        return FlameOutput(vertices, joints, transforms, feature, shaped, rest_joints)


def canonical_pose(batch: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(B, 15) GANHead's canonical pose: all zero except the jaw opened 0.2 rad about x."""
    pose = torch.zeros(batch, POSE_DIM, dtype=dtype)
    pose[:, 6] = CANONICAL_JAW
    return pose
