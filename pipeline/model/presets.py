"""Network sizes of the GANHead model: the ``paper`` preset and a ``small`` one for 2 CPU cores.

``paper`` follows the official configs layer for layer (docs/model.md §2, §5.7),
with the upstream bug of docs/model.md §9.1 fixed: the colour network's latent is ``dim_color + 65``.
``small`` keeps every structural choice (PE, skips, feature taps, the bases head, the AdaIN
generator) and shrinks widths, code sizes and the feature volume, and uses ReLU / SiLU instead of
Softplus(β=100), which measured 4-5x slower on CPU (docs/model.md §7.3).

A preset is plain data: `pipeline.model.networks`, `pipeline.model.generator` and
`pipeline.model.deformer` build modules from it; ``dataclasses.replace`` derives variants.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from pipeline.errors import UserError

N_BETAS = 100  # FLAME identity coefficients β fed to D
N_EXPRESSION = 50  # FLAME expression coefficients ψ (columns of the expression bases E)
POSE_DIM = 15  # FLAME pose θ, axis-angle of [root, neck, jaw, left_eye, right_eye]
THETA_COND_DIM = POSE_DIM + N_EXPRESSION  # 65: the pose-and-expression condition of T
N_JOINTS = 5
POSE_FEATURE_DIM = 36  # R − I of the 4 non-root joints
BASES_HEAD_DIM = POSE_FEATURE_DIM * 3 + 3 * N_EXPRESSION  # 258 = P (36×3) then E (3×50)

ACTIVATIONS = ("softplus", "relu", "silu")


@dataclass(frozen=True)
class MLPSpec:
    """One implicit MLP: ``depth`` hidden layers of ``width``, i.e. ``depth + 1`` linear layers.

    Attributes:
        width: hidden width.
        depth: number of hidden layers; linear layers are indexed l = 0..depth.
        multires: NeRF positional-encoding frequencies 2^0..2^(multires-1); 0 means raw xyz.
        skip_in: layers whose input is ``cat(h, PE(x)) / sqrt(2)``; layer ``l - 1`` then
            outputs ``width - PE_dim`` channels.
        activation: hidden activation, one of ``ACTIVATIONS``.
        softplus_beta: β of Softplus when ``activation == "softplus"``.
        weight_norm: weight normalisation on every linear layer.
        geometric_init: IDR/SAL initialisation (positive inside a sphere), G only.
        init_bias: bias of the last layer under geometric init.
        feature_layer: hidden layer whose activation is returned as the feature; -1 = the last
            hidden layer (``depth - 1``).
    """

    width: int
    depth: int
    multires: int = 0
    skip_in: tuple[int, ...] = ()
    activation: str = "softplus"
    softplus_beta: float = 100.0
    weight_norm: bool = True
    geometric_init: bool = False
    init_bias: float = 1.0
    feature_layer: int = -1

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation {self.activation!r}: expected one of {ACTIVATIONS}")
        if any(not 0 < s <= self.depth for s in self.skip_in):
            raise ValueError(f"skip_in {self.skip_in}: layers must be in 1..{self.depth}")

    @property
    def pe_dim(self) -> int:
        """Width of the embedded point: 3 + 3·2·multires."""
        return 3 + 6 * self.multires

    @property
    def feature_index(self) -> int:
        """The hidden layer whose activation is the returned feature (0-based)."""
        return self.depth - 1 if self.feature_layer < 0 else self.feature_layer


@dataclass(frozen=True)
class GeneratorSpec:
    """The 3D style-based feature-volume generator (docs/model.md §2.2).

    Attributes:
        base_channels: channels of the learned constant (and of the first AdaIN).
        base_size: (D, H, W) of the learned constant.
        n_blocks: upsample ×2 + Conv3d blocks; all but the last are followed by AdaIN.
        min_channels: block k outputs ``max(c_in // 2, min_channels)`` channels.
        leaky_slope: negative slope of every leaky ReLU.
        const_init_std: the constant is initialised as ``const_init_std · randn``.
    """

    base_channels: int = 256
    base_size: tuple[int, int, int] = (2, 8, 8)
    n_blocks: int = 3
    min_channels: int = 64
    leaky_slope: float = 0.01
    const_init_std: float = 0.002

    @property
    def block_channels(self) -> tuple[int, ...]:
        """Output channels of each block."""
        out, c = [], self.base_channels
        for _ in range(self.n_blocks):
            c = max(c // 2, self.min_channels)
            out.append(c)
        return tuple(out)

    @property
    def out_channels(self) -> int:
        """Channels of the output feature volume (64 in the paper)."""
        return self.block_channels[-1] if self.n_blocks else self.base_channels

    @property
    def volume_size(self) -> tuple[int, int, int]:
        """(D, H, W) of the output feature volume: (16, 64, 64) in the paper."""
        f = 2**self.n_blocks
        return (self.base_size[0] * f, self.base_size[1] * f, self.base_size[2] * f)


@dataclass(frozen=True)
class RootFindingSpec:
    """Broyden correspondence search (docs/model.md §3.2).

    Attributes:
        max_steps: Broyden steps in stage 1 (50 in the paper).
        max_steps_fine: Broyden steps in stage 2 / fine queries (10 in the paper).
        cvg_thresh: a candidate converged when its best residual norm is below this (model frame).
        dvg_thresh: a candidate diverged (and is frozen) when its residual norm reaches this.
        eps: keeps the Broyden update's denominator away from zero.
        init_bones: bones whose one-hot inverse skinning gives the initial guesses.
    """

    max_steps: int = 50
    max_steps_fine: int = 10
    cvg_thresh: float = 1e-5
    dvg_thresh: float = 1.0
    eps: float = 1e-6
    init_bones: tuple[int, ...] = (0, 1, 2, 3, 4)


@dataclass(frozen=True)
class Preset:
    """All sizes of one GANHead model.

    Attributes:
        name: preset name.
        dim_shape: n_s, size of z_shape.
        dim_detail: n_d, size of z_detail.
        dim_color: n_c, size of z_color.
        generator: the feature-volume generator.
        occupancy: G's MLP (conditioned at l0 on the sampled volume feature).
        normal: N's MLP (conditioned at l0 on z_detail and G's feature).
        color: T's MLP (conditioned at l0 on z_color ⊕ θ ⊕ ψ and G's ⊕ N's features).
        bases: C's MLP (no conditioning; the bases head taps ``bases.feature_layer``).
        deshape: D's MLP (conditioned at l0 on β).
        soft_blend: W = softmax(soft_blend · logits).
        roots: Broyden settings.
        template_prior: G predicts a residual over the head model's canonical template
            (`pipeline.model.template_prior`); off in the paper's formulation.
        part_classes: width of the part head on G's feature (`pipeline.asset.AVATAR_PARTS`), 0 = none.
        uv_components: K, the leading columns of z_color that drive a linear texture model in the
            template's UV atlas (face and eye colour); 0 = colour from T alone, as in the paper.
        uv_size: that texture's width and height, texels.
    """

    name: str
    dim_shape: int
    dim_detail: int
    dim_color: int
    generator: GeneratorSpec
    occupancy: MLPSpec
    normal: MLPSpec
    color: MLPSpec
    bases: MLPSpec
    deshape: MLPSpec
    soft_blend: float = 20.0
    roots: RootFindingSpec = field(default_factory=RootFindingSpec)
    template_prior: bool = False
    part_classes: int = 0
    uv_components: int = 0
    uv_size: int = 256

    @property
    def feature_dim(self) -> int:
        """G's feature f_s: the last hidden layer's width (229 in the paper)."""
        return _layer_out(self.occupancy, self.occupancy.feature_index)

    @property
    def normal_feature_dim(self) -> int:
        """N's feature f_n (256 in the paper)."""
        return _layer_out(self.normal, self.normal.feature_index)

    @property
    def color_latent_dim(self) -> int:
        """T's latent at l0: n_c + 65 (the fix of the upstream 129)."""
        return self.dim_color + THETA_COND_DIM


def _layer_out(spec: MLPSpec, layer: int) -> int:
    """Output width of hidden layer ``layer``: reduced before a skip layer."""
    return spec.width - spec.pe_dim if (layer + 1) in spec.skip_in else spec.width


PAPER = Preset(
    name="paper",
    dim_shape=256,
    dim_detail=128,
    dim_color=256,
    generator=GeneratorSpec(),
    occupancy=MLPSpec(width=256, depth=4, multires=4, skip_in=(4,), geometric_init=True, init_bias=1.0),
    normal=MLPSpec(width=256, depth=8, multires=6, skip_in=(4,)),
    color=MLPSpec(width=256, depth=8, multires=6, skip_in=(4,)),
    bases=MLPSpec(width=128, depth=4, feature_layer=2),
    deshape=MLPSpec(width=128, depth=4),
)

# ``small`` is trained in the data frame (`pipeline.training.dataset.data_frame`: a bust spans ±0.9,
# about 3.6 units per metre against the reference frame's 6), so its encodings reach two octaves
# higher than a literal shrink of ``paper`` would: G's PE period 0.2 units (≈ 5.5 cm), T's 0.05
# (≈ 1.4 cm: lips, brows, eyes), and a volume 32 deep instead of 16 (≈ 1.7 cm per voxel front to
# back). C gets a 3-frequency PE (shortest period 1.6 units, smooth enough for Broyden) so the
# lip line of the skinning weights and the face-only expression bases can be resolved.
SMALL = Preset(
    name="small",
    dim_shape=64,
    dim_detail=32,
    dim_color=32,
    generator=GeneratorSpec(base_channels=64, base_size=(4, 8, 8), n_blocks=3, min_channels=16),
    occupancy=MLPSpec(
        width=128, depth=4, multires=6, skip_in=(4,), activation="relu", geometric_init=True, init_bias=1.0
    ),
    normal=MLPSpec(width=128, depth=4, multires=8, skip_in=(2,), activation="relu"),
    color=MLPSpec(width=128, depth=4, multires=8, skip_in=(2,), activation="relu"),
    bases=MLPSpec(width=64, depth=4, multires=3, activation="silu", feature_layer=2),
    deshape=MLPSpec(width=64, depth=4, activation="silu"),
)

# ``anchored``: ``small`` plus what the paper does not have, each measurable on its own (README ablation):
# G as a residual over the head model's canonical template (sharp face geometry from step 0), a
# part head on G's feature (skin, eyes, hair, clothing: the asset splits into meshes), and a
# 16-component linear texture model in the template's UV atlas for face colour, driven by the
# first 16 of 48 z_color columns (T keeps 32 of its own and colours hair, neck and clothing).
ANCHORED = replace(
    SMALL,
    name="anchored",
    dim_color=48,
    occupancy=replace(SMALL.occupancy, geometric_init=False),
    template_prior=True,
    part_classes=5,
    uv_components=16,
)

PRESETS: dict[str, Preset] = {"paper": PAPER, "small": SMALL, "anchored": ANCHORED}


def get_preset(name: str) -> Preset:
    """The preset called ``name``.

    Raises:
        UserError: ``name`` is not one of `PRESETS`.
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise UserError(f"model preset {name!r}: expected one of {', '.join(PRESETS)}") from None
