"""sampler.py: few-step DDIM sampling with the torch models (evaluation during training).

The schedule, the DDIM update and the classifier-free guidance are those of
:mod:`crossgen.generate` (one definition, numpy); this module only wraps the torch
modules into the callables it expects, so a torch sample and an ONNX sample of the
same weights and seed agree up to the export's float tolerance.
"""

from __future__ import annotations

import numpy as np
import torch

from crossgen.generate import (
    DEFAULT_VIEW,
    clean_occupancy,
    sample_codes,
    sample_occupancy,
    sketch_ink,
)
from crossgen.sketch import lift_table
from training.diffusion.model import DiffusionConfig, SpatialSketchEncoder


def torch_callables(models: dict[str, torch.nn.Module]):
    """``(embed, occupancy, latent)`` numpy-in, numpy-out callables of the three modules."""

    encoder = models["sketch_encoder"]

    def embed(ink: np.ndarray, view: str | None = None) -> tuple[np.ndarray, ...]:
        args = [torch.from_numpy(ink)]
        if isinstance(encoder, SpatialSketchEncoder):
            table = lift_table(view or DEFAULT_VIEW, encoder.grid, ink.shape[-1] // 8)
            args.append(torch.from_numpy(np.repeat(table[None], len(ink), axis=0)))
        with torch.no_grad():
            out = encoder(*args)
        return tuple(o.numpy() for o in out) if isinstance(out, tuple) else (out.numpy(),)

    def occupancy(x: np.ndarray, t: float, *cond: np.ndarray) -> np.ndarray:
        tt = torch.full((len(x),), t, dtype=torch.float32)
        with torch.no_grad():
            return models["occupancy_denoiser"](
                torch.from_numpy(x), tt, *(torch.from_numpy(c) for c in cond)
            ).numpy()

    def latent(z: np.ndarray, t: float, occ: np.ndarray) -> np.ndarray:
        tt = torch.full((len(z),), t, dtype=torch.float32)
        with torch.no_grad():
            return models["latent_denoiser"](torch.from_numpy(z), tt, torch.from_numpy(occ)).numpy()

    return embed, occupancy, latent


def sample(
    models: dict[str, torch.nn.Module],
    cfg: DiffusionConfig,
    image: np.ndarray,
    *,
    seed: int = 0,
    steps: int = 20,
    guidance: float = 2.0,
    view: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy and codes for one sketch image.

    Parameters
    ----------
    image : (s, s) uint8 sketch (dark lines on paper), ``s = cfg.sketch_size``
    view : the sketch's view (spatial conditioning; default ``DEFAULT_VIEW``)

    Returns
    -------
    occ : (g, g, g) bool
    codes : (g, g, g, c) float32
    """
    for m in models.values():
        m.eval()
    embed, occupancy, latent = torch_callables(models)
    config = cfg.to_dict()
    cond = embed(sketch_ink(image)[None, None], view)
    occ = sample_occupancy(occupancy, cond, config, seed=seed, steps=steps, guidance=guidance)
    occ = clean_occupancy(occ)  # as crossgen.generate.run does
    if not occ.any():
        return occ, np.zeros(occ.shape + (cfg.latent_channels,), np.float32)
    return occ, sample_codes(latent, occ, config, seed=seed, steps=steps)
