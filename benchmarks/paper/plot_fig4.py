"""Fig. 4 of [ZLS24]: viscosity against shear rate in the thinning and thickening intervals.

Draws, for the Fig. 1 material (physics.md §6: α0 = 0.55, β0 = 0.25, η0 = 6 Pa·s, η_max = 10 Pa·s,
λ = 6 ms; l = 10 s, N = 5, n = 1.2) and the α_2 of its seven letters (0.1 … 0.9):

* left: the solution viscosity η_s(γ) of eq. 31 (:func:`torchsph.rheology.effective_viscosity`);
  flat at κη0 for α_2 ≤ α0, thickening from η_s(0) to κη0 for α_2 > α0;
* right: the apparent steady-shear polymer viscosity η_app = σ_xy/γ̇ = c η_s(γ̇) C_xy/(λ γ̇) of the
  full model (eqs. 16–20, 27, 31, τ_σ = λ), where C is the steady simple-shear solution of eq. 18
  (:func:`torchsph.viscoelastic.steady_shear_conformation`); the β term thins the α_2 < α0 curves.

Usage:
    python benchmarks/paper/plot_fig4.py --out fig4.png [--json fig4.json] [--beta-scaling rate|giesekus]

References:
    [ZLS24] Y. Zhang, L. Shen et al., "Multiphase Viscoelastic Non-Newtonian Fluid Simulation",
        Computer Graphics Forum (SCA 2024), Fig. 4, eqs. 27–31.
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

from torchsph.rheology import effective_viscosity, thickening_warning, thinning_factor
from torchsph.rheology.cross1965 import CROSS_L, CROSS_N
from torchsph.viscoelastic import steady_shear_conformation

#: Fig. 1 material (physics.md §6) and the library's Cross defaults (docs/physics_decisions.md).
PARAMS = dict(alpha0=0.55, beta0=0.25, eta0=6.0, eta_max=10.0, relaxation_time=0.006,
              cross_l=CROSS_L, cross_N=CROSS_N, kappa_n=1.2, epsilon=1e-6)
#: polymer fractions of the letters S, C, A, 2, 0, 2, 4 of Fig. 1 (sorted).
ALPHA2 = [0.1, 0.3, 0.4, 0.5, 0.6, 0.7, 0.9]


def compute(beta_scaling: str = "rate", n_rates: int = 141, rate_min: float = 1e-3,
            rate_max: float = 1e4) -> dict:
    """All plotted values: η_s(γ) and η_app(γ) for every α_2 of :data:`ALPHA2`."""
    p = PARAMS
    g = torch.logspace(torch.log10(torch.tensor(rate_min)).item(),
                       torch.log10(torch.tensor(rate_max)).item(), n_rates, dtype=torch.float64)
    out = {"params": dict(p, beta_scaling=beta_scaling, stress_time_scale="lambda",
                          rheology_variant="paper"),
           "shear_rate": g.tolist(), "alpha2": ALPHA2, "eta_s": [], "eta_app": [], "beta": []}
    for a in ALPHA2:
        a2 = torch.full_like(g, a)
        eta_s = effective_viscosity(a2, g, p["eta0"], p["eta_max"], p["alpha0"], p["cross_l"],
                                    p["cross_N"], p["kappa_n"], p["epsilon"])
        beta = thinning_factor(a2, p["beta0"], p["alpha0"], p["epsilon"])
        C = steady_shear_conformation(g, p["relaxation_time"], beta, beta_scaling=beta_scaling)
        eta_app = a * eta_s * C[:, 0, 1] / (p["relaxation_time"] * g)
        out["eta_s"].append(eta_s.tolist())
        out["eta_app"].append(eta_app.tolist())
        out["beta"].append(float(beta[0]))
    out["warning"] = thickening_warning(p["eta0"], p["eta_max"], p["alpha0"], p["kappa_n"])
    return out


def plot(data: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = data["shear_rate"]
    a0 = data["params"]["alpha0"]
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.3), constrained_layout=True)
    for n, a in enumerate(data["alpha2"]):
        col = cmap(n / max(len(data["alpha2"]) - 1, 1))
        ls = "--" if a <= a0 else "-"
        lab = f"α₂ = {a:.1f} ({'thinning' if a < a0 else 'thickening'} interval)"
        axes[0].loglog(g, data["eta_s"][n], ls, color=col, label=lab)
        axes[1].loglog(g, data["eta_app"][n], ls, color=col, label=lab)
    p = data["params"]
    axes[0].set_title("solution viscosity η_s(γ), eq. 31")
    axes[0].set_ylabel("η_s [Pa·s]")
    axes[1].set_title(f"apparent polymer viscosity σ_xy/γ̇ (steady shear, β: {p['beta_scaling']})")
    axes[1].set_ylabel("c·η_s·C_xy/(λγ̇) [Pa·s]")
    for ax in axes:
        ax.set_xlabel("shear rate γ [1/s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.suptitle(f"Fig. 4 reproduction, Fig. 1 material: α0={p['alpha0']}, β0={p['beta0']} 1/s, "
                 f"η0={p['eta0']}, η_max={p['eta_max']} Pa·s, λ={p['relaxation_time']} s, "
                 f"l={p['cross_l']} s, N={p['cross_N']}", fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="fig4.png", help="output PNG")
    ap.add_argument("--json", default=None, help="also write the plotted values as JSON")
    ap.add_argument("--beta-scaling", default="rate", choices=["rate", "giesekus"])
    args = ap.parse_args(argv)
    data = compute(args.beta_scaling)
    g = data["shear_rate"]
    picks = [0, len(g) // 4, len(g) // 2, 3 * len(g) // 4, len(g) - 1]
    print("alpha2  beta   " + "  ".join(f"eta_s(γ={g[k]:.0e})" for k in picks))
    for n, a in enumerate(data["alpha2"]):
        print(f"{a:5.2f}  {data['beta'][n]:.3f}  "
              + "  ".join(f"{data['eta_s'][n][k]:14.4g}" for k in picks))
    print("alpha2  " + "  ".join(f"eta_app(γ={g[k]:.0e})" for k in picks))
    for n, a in enumerate(data["alpha2"]):
        print(f"{a:5.2f}  " + "  ".join(f"{data['eta_app'][n][k]:16.4g}" for k in picks))
    if data["warning"]:
        print("warning:", data["warning"])
    plot(data, args.out)
    print(f"wrote {args.out}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(data, fh)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
