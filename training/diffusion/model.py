"""model.py: the two denoisers of the sketch-conditioned latent diffusion, and the sketch encoder.

Stage 1, :class:`OccupancyDenoiser`: dense diffusion of the coarse occupancy of the
latent grid (``grid``^3 cells, +1 occupied, -1 empty), conditioned on a sketch
embedding from :class:`SketchEncoder` (a small CNN trained here from scratch).
Stage 2, :class:`LatentDenoiser`: fills the occupied cells with latent codes,
conditioned on that occupancy. At 16^3 cells a dense 3-D convolution masked to the
occupied cells is cheaper than neighbour tables and exports to plain ONNX ops; the
empty cells are zeroed on input and output and carry no loss.

Both denoisers predict the clean sample ``x0`` from ``(x_t, t)``; ``t`` is the
diffusion time in [0, 1] (see :mod:`crossgen.generate` for the schedule and the
DDIM sampler). The condition vector of stage 1 is all zeros for "no sketch": the
training drops the sketch with probability ``cond_drop`` so that classifier-free
guidance can mix the two predictions.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as nnf


@dataclass
class DiffusionConfig:
    """Sizes of the diffusion models; saved beside the weights and in the ONNX JSON."""

    grid: int = 16  # coarse latent grid side (the autoencoder's latent resolution)
    latent_channels: int = 64  # channels of one cell's code
    sketch_size: int = 128  # sketch images are sketch_size^2 grey
    cond_dim: int = 128  # sketch embedding width
    occ_width: int = 16  # stage-1 UNet channels at full resolution (x2, x4 deeper)
    latent_width: int = 32  # stage-2 UNet channels at full resolution
    time_dim: int = 64  # sinusoidal time embedding width
    cond_drop: float = 0.1  # probability of training stage 1 without its sketch
    code_clip: float = 1.0  # codes are scaled into [-code_clip, code_clip]
    codec: str = "sdf"  # "sdf" (4^3 SDF samples per cell) or "autoencoder"
    spatial: int = 0  # channels of the sketch feature map lifted into the grid; 0 = vector only
    latent_scale: list[float] | None = None  # per-channel code scale (codec autoencoder)

    def to_dict(self) -> dict:
        """Plain dict of the fields (JSON friendly)."""
        return asdict(self)


def time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of diffusion times.

    t : (b,) float in [0, 1]  ->  (b, dim) float
    """
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, dtype=torch.float32) / half)
    angles = 1000.0 * t[:, None] * freqs[None, :]  # (b, half)
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)


class ResBlock3d(nn.Module):
    """Two 3x3x3 convolutions with a FiLM (scale, shift) from the embedding, residual."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int) -> None:
        super().__init__()
        self.norm1 = nn.GroupNorm(min(8, c_in), c_in)
        self.conv1 = nn.Conv3d(c_in, c_out, 3, padding=1)
        self.film = nn.Linear(emb_dim, 2 * c_out)
        self.norm2 = nn.GroupNorm(min(8, c_out), c_out)
        self.conv2 = nn.Conv3d(c_out, c_out, 3, padding=1)
        self.skip = nn.Conv3d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.conv1(nnf.silu(self.norm1(x)))  # (b, c_out, d, d, d)
        scale, shift = self.film(emb)[:, :, None, None, None].chunk(2, dim=1)
        h = self.norm2(h) * (1 + scale) + shift
        h = self.conv2(nnf.silu(h))
        return h + self.skip(x)


class UNet3d(nn.Module):
    """A three-level 3-D UNet (d -> d/2 -> d/4 and back) conditioned on one embedding."""

    def __init__(self, c_in: int, c_out: int, width: int, emb_dim: int) -> None:
        super().__init__()
        w1, w2, w3 = width, 2 * width, 4 * width
        self.inp = nn.Conv3d(c_in, w1, 3, padding=1)
        self.down1 = ResBlock3d(w1, w1, emb_dim)
        self.pool1 = nn.Conv3d(w1, w2, 2, stride=2)
        self.down2 = ResBlock3d(w2, w2, emb_dim)
        self.pool2 = nn.Conv3d(w2, w3, 2, stride=2)
        self.mid = ResBlock3d(w3, w3, emb_dim)
        self.up2 = nn.ConvTranspose3d(w3, w2, 2, stride=2)
        self.dec2 = ResBlock3d(2 * w2, w2, emb_dim)
        self.up1 = nn.ConvTranspose3d(w2, w1, 2, stride=2)
        self.dec1 = ResBlock3d(2 * w1, w1, emb_dim)
        self.out = nn.Conv3d(w1, c_out, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h1 = self.down1(self.inp(x), emb)  # (b, w, d, d, d)
        h2 = self.down2(self.pool1(h1), emb)  # (b, 2w, d/2, ...)
        h3 = self.mid(self.pool2(h2), emb)  # (b, 4w, d/4, ...)
        u2 = self.dec2(torch.cat([self.up2(h3), h2], dim=1), emb)  # (b, 2w, d/2, ...)
        u1 = self.dec1(torch.cat([self.up1(u2), h1], dim=1), emb)  # (b, w, d, ...)
        return self.out(nnf.silu(u1))


class SketchEncoder(nn.Module):
    """Sketch image -> embedding: five strided convolutions, then a linear layer.

    Input ``ink (b, 1, s, s)`` float in [0, 1], 1 where the sketch has a line.
    """

    def __init__(self, cfg: DiffusionConfig) -> None:
        super().__init__()
        chans = [1, 16, 32, 64, 96, 128]
        layers: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(a, b, 4, stride=2, padding=1), nn.GroupNorm(8, b), nn.SiLU()]
        self.convs = nn.Sequential(*layers)
        side = cfg.sketch_size // 32
        self.proj = nn.Linear(128 * side * side, cfg.cond_dim)

    def forward(self, ink: torch.Tensor) -> torch.Tensor:
        h = self.convs(ink)  # (b, 128, s/32, s/32)
        return self.proj(h.flatten(1))  # (b, cond_dim)


class SpatialSketchEncoder(SketchEncoder):
    """Sketch image -> embedding vector plus a feature grid lifted into the 3-D cells.

    The sketch is an orthographic view, so a cell's features are those of the pixel its
    centre projects to: the third convolution's map (side ``s/8``) is turned into
    ``cfg.spatial`` channels and gathered at ``lift (b, g^3)`` (flat pixel indices of the
    cells for the sketch's view, :func:`crossgen.sketch.lift_table`). Inputs ``ink (b, 1,
    s, s)``, ``lift (b, g^3) int64``; outputs ``cond (b, cond_dim)`` and ``cond_grid (b,
    spatial, g, g, g)``.
    """

    def __init__(self, cfg: DiffusionConfig) -> None:
        super().__init__(cfg)
        self.grid = cfg.grid
        self.lift_conv = nn.Conv2d(64, cfg.spatial, 1)

    def forward(self, ink: torch.Tensor, lift: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.convs[:9](ink)  # (b, 64, s/8, s/8): three conv-norm-act blocks
        cond = self.proj(self.convs[9:](h).flatten(1))  # (b, cond_dim)
        f = self.lift_conv(h).flatten(2)  # (b, spatial, (s/8)^2)
        idx = lift.unsqueeze(1).expand(-1, f.shape[1], -1)  # (b, spatial, g^3)
        g = self.grid  # unflatten keeps the batch dynamic in the exported graph
        return cond, torch.gather(f, 2, idx).unflatten(2, (g, g, g))


class OccupancyDenoiser(nn.Module):
    """Stage 1: ``(occ_t (b, 1, g, g, g), t (b,), cond (b, cond_dim)[, cond_grid]) -> occ_0``.

    With ``cfg.spatial`` the lifted sketch features ``cond_grid (b, spatial, g, g, g)``
    enter as extra input channels; all zeros (like ``cond``) means "no sketch".
    """

    def __init__(self, cfg: DiffusionConfig) -> None:
        super().__init__()
        self.cfg = cfg
        emb = 4 * cfg.time_dim
        self.time_mlp = nn.Sequential(nn.Linear(cfg.time_dim, emb), nn.SiLU(), nn.Linear(emb, emb))
        self.cond_mlp = nn.Sequential(nn.Linear(cfg.cond_dim, emb), nn.SiLU(), nn.Linear(emb, emb))
        self.unet = UNet3d(1 + cfg.spatial, 1, cfg.occ_width, emb)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                cond_grid: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
        emb = self.time_mlp(time_embedding(t, self.cfg.time_dim)) + self.cond_mlp(cond)
        if cond_grid is not None:
            x = torch.cat([x, cond_grid], dim=1)  # (b, 1 + spatial, g, g, g)
        return self.unet(x, nnf.silu(emb))


class LatentDenoiser(nn.Module):
    """Stage 2: ``(z_t (b, c, g, g, g), t (b,), occ (b, 1, g, g, g) in {0, 1}) -> z_0``.

    Inputs and output are multiplied by ``occ``: only occupied cells carry codes.
    """

    def __init__(self, cfg: DiffusionConfig) -> None:
        super().__init__()
        self.cfg = cfg
        emb = 4 * cfg.time_dim
        self.time_mlp = nn.Sequential(nn.Linear(cfg.time_dim, emb), nn.SiLU(), nn.Linear(emb, emb))
        c = cfg.latent_channels
        self.unet = UNet3d(c + 1, c, cfg.latent_width, emb)

    def forward(self, z: torch.Tensor, t: torch.Tensor, occ: torch.Tensor) -> torch.Tensor:
        emb = nnf.silu(self.time_mlp(time_embedding(t, self.cfg.time_dim)))
        h = self.unet(torch.cat([z * occ, occ], dim=1), emb)  # (b, c, g, g, g)
        return h * occ


def build_models(cfg: DiffusionConfig) -> dict[str, nn.Module]:
    """The three trained modules by their ONNX graph names."""
    if cfg.grid % 4:
        raise ValueError(f"grid must be a multiple of 4 (two poolings), not {cfg.grid}")
    if cfg.sketch_size % 32:
        raise ValueError(f"sketch size must be a multiple of 32, not {cfg.sketch_size}")
    if cfg.spatial < 0:
        raise ValueError(f"spatial channels must be >= 0, not {cfg.spatial}")
    return {
        "sketch_encoder": SpatialSketchEncoder(cfg) if cfg.spatial else SketchEncoder(cfg),
        "occupancy_denoiser": OccupancyDenoiser(cfg),
        "latent_denoiser": LatentDenoiser(cfg),
    }
