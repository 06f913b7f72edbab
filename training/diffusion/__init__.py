"""Sketch-conditioned latent diffusion (paper section 4.4): data, models, training, sampling.

Torch only (except :mod:`training.diffusion.shapes` and :mod:`training.diffusion.latents`);
the torch-free runtime is :mod:`crossgen.generate`.
"""
