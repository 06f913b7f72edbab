"""config.py: the model configuration, saved with every checkpoint.

``ModelConfig`` fully determines the network: :func:`training.model.build_model`
rebuilds it from ``asdict(cfg)`` alone. Presets: ``paper`` (256^3 input, the
channel widths of the paper), ``small`` (64^3 input, the CPU-trained default),
``res128`` (128^3 input) and ``tiny`` (tests).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields


@dataclass
class ModelConfig:
    """Architecture of the sparse autoencoder (sizes per level, coarse last in the encoder)."""

    name: str = "small"
    input_res: int = 64  # input grid; voxels per axis (paper: 256)
    latent_res: int = 16  # latent grid (paper: 16)
    encoder_channels: tuple[int, ...] = (32, 64, 128)  # one per encoder level, input first
    latent_dim: int = 128  # latent code size per 16^3 voxel (paper: 128)
    decoder_channels: tuple[int, ...] = (128, 64, 32)  # at 16^3, 32^3, 64^3 (paper)
    decoder_blocks: int = 1  # residual blocks (2 convs each) per decoder level
    head_hidden: int = 64  # width of the SDF and cross-field MLPs
    head_layers: int = 2  # hidden layers of each MLP
    in_features: int = 6  # voxel feature: mean normal (3) + mean offset (3) [+ n n^T (6)]
    sdf_scale: float = 0.02  # the SDF head's output is multiplied by this (shell width)
    cf_output: str = "vector"  # cross-field head: "vector" (paper, 3) or "tensor" (6)

    def __post_init__(self) -> None:
        self.encoder_channels = tuple(self.encoder_channels)
        self.decoder_channels = tuple(self.decoder_channels)
        levels = self.encoder_levels
        if self.input_res != self.latent_res * 2**levels:
            raise ValueError(
                f"input_res {self.input_res} must be latent_res {self.latent_res} * 2**"
                f"(len(encoder_channels) - 1) = {self.latent_res * 2**levels}"
            )
        if self.decoder_channels[0] != self.latent_dim:
            raise ValueError("decoder_channels[0] must equal latent_dim")
        if len(self.decoder_channels) < 2:
            raise ValueError("the decoder needs at least one upsampling level")
        if self.in_features not in (6, 12):
            raise ValueError(f"in_features must be 6 or 12 (moments), not {self.in_features}")
        if self.cf_output not in ("vector", "tensor"):
            raise ValueError(f"cf_output must be 'vector' or 'tensor', not {self.cf_output!r}")

    @property
    def voxel_moments(self) -> bool:
        """Whether the voxel features carry the normal second moment (``in_features`` 12)."""
        return self.in_features == 12

    @property
    def cf_channels(self) -> int:
        """Columns of the cross-field head's output."""
        return 6 if self.cf_output == "tensor" else 3

    @property
    def encoder_levels(self) -> int:
        """Number of stride-2 encoder steps."""
        return len(self.encoder_channels) - 1

    @property
    def output_res(self) -> int:
        """Resolution of the final feature grid."""
        return self.latent_res * 2 ** (len(self.decoder_channels) - 1)

    def to_dict(self) -> dict:
        """Plain-JSON dict (tuples become lists)."""
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown model config keys: {sorted(unknown)}")
        return cls(**d)


#: The shipped variant: normal moments in, tensor cross field out (docs/MODEL.md says why).
_CF = {"in_features": 12, "cf_output": "tensor"}

PRESETS: dict[str, ModelConfig] = {
    "small": ModelConfig(**_CF),
    "paper": ModelConfig(
        name="paper",
        input_res=256,
        encoder_channels=(16, 32, 64, 128, 128),
        decoder_blocks=2,
        **_CF,
    ),
    "res128": ModelConfig(name="res128", input_res=128, encoder_channels=(16, 32, 64, 128), **_CF),
    "tiny": ModelConfig(
        name="tiny",
        input_res=32,
        encoder_channels=(8, 16),
        latent_dim=16,
        decoder_channels=(16, 16, 8),
        head_hidden=16,
        head_layers=1,
        **_CF,
    ),
}


def preset(name: str) -> ModelConfig:
    """A copy of a named preset (``small``, ``paper``, ``tiny``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown config {name!r}; expected one of {sorted(PRESETS)}")
    return ModelConfig.from_dict(PRESETS[name].to_dict())


@dataclass
class TrainConfig:
    """Optimisation settings of ``python -m training.train``."""

    steps: int = 20_000
    lr: float = 1e-3
    lr_min: float = 1e-4  # cosine decay floor
    warmup: int = 200
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    w_occ: float = 1.0  # paper: 1
    w_cf: float = 1.0  # paper: 1
    w_sdf: float = 1.0  # paper: 1, on SDF / sdf_scale (see docs/MODEL.md)
    w_kl: float = 1e-6  # paper: 1e-6
    cf_loss: str = "tensor"  # "tensor" regression, "rosy4" (uncombed), or angle: "paper", "cos4"
    n_cf: int = 8192  # cross-field supervision points per draw
    n_sdf: int = 8192  # SDF queries per draw
    family_weights: dict = field(default_factory=dict)  # {family: w}: draw oversampling
    val_every: int = 500
    val_shapes: int = 12
    save_every_s: float = 300.0
    log_every: int = 10
    seed: int = 0
    threads: int = 2
    extra: dict = field(default_factory=dict)
