"""torchsph: batched PyTorch SPH for multiphase viscoelastic non-Newtonian fluids (Zhang, Shen et al., SCA 2024)."""
import os as _os

__version__ = "0.1.0"

# OpenMP threads sleep between parallel regions unless the environment says otherwise: busy-waiting threads made
# 2-thread steps 10x slower on a machine shared with another process (torchsph.threads, docs/performance.md). Read
# by OpenMP when torch loads: effective where torchsph is imported first (the torchsph and datagen commands).
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
