"""torchsph: batched PyTorch SPH for multiphase viscoelastic non-Newtonian fluids (Zhang, Shen et al., SCA 2024)."""
__version__ = "0.1.0"
