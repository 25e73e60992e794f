"""One place for the discretisation relations every tool relies on (physics.md §0), and the layout of
trajectory files.

* spacing s = 2r (the lattice spacing, the particle "diameter");
* support radius h = 4r = 2s (the paper's h in eq. 1);
* rest volume V0 = s^D, or in 2D by default the calibrated V0 = 1/Σ_j W(x_j) over an infinite
  square lattice (the 2D lattice is 0.086 % over-dense with s², more than the solver tolerance).

These lattice relations are defined in :mod:`torchsph.lattice` and re-exported here. The solver,
the trajectory and dataset writers, render, evaluate and the surrogate's metrics read them from
here (or from the attributes the writers store), never from a formula of their own.
"""
from __future__ import annotations

import math

from .lattice import lattice_offsets, lattice_volume, rest_volume, spacing, support_radius

__all__ = ["spacing", "support_radius", "rest_volume", "lattice_offsets", "lattice_volume"]


# =============================================================================================
# Trajectory files: fields, diagnostics and the attributes every file carries
# =============================================================================================

#: Per-frame particle fields with their per-particle trailing shapes ("D": dimension, "K": phases).
FIELDS: dict = {
    "position": ("D",),       # m, mixture-particle positions (fluid first, then walls)
    "velocity": ("D",),       # m/s, mixture velocity v̄ (walls: prescribed)
    "alpha": ("K",),          # phase volume fractions (wall rows 0)
    "conformation": ("D", "D"),  # conformation tensor C (wall rows I)
    "viscosity": (),          # η_s (ours) or Σ α_k μ_k (imm), as the scene reads it: Pa s, or m²/s (kinematic)
    "drag": (),               # C_d (eq. 32)
    "volume_ratio": (),       # φ (eq. 15)
}
REQUIRED_FIELDS = ("position", "velocity", "alpha")
OPTIONAL_FIELDS = tuple(k for k in FIELDS if k not in REQUIRED_FIELDS)

#: Per-frame diagnostics of each scene (diagnostics/<name>, (T,) unless noted): meaning.
DIAGNOSTICS: dict = {
    "time": "simulated time of the frame, s (its length is the scene's frame count)",
    "mean_volume_error": "mean over the frame's steps of mean_i (φ_i − 1)+",
    "max_volume_error": "max over the frame's steps of max_i (φ_i − 1)",
    "pressure_iterations": "mean Jacobi iterations of the incompressibility pass per step",
    "divergence_iterations": "mean Jacobi iterations of the divergence pass per step",
    "pressure_capped_steps": "steps of the frame whose incompressibility pass hit solver.max_iterations",
    "alpha_guard_max": "largest α change made by the transport round-off guard (batch-wide)",
    "limited_fraction": "mean fraction of particles the transport limiter touched (batch-wide)",
    "conformation_clamps": "SPD-safeguard clamps of C in the frame's steps",
    "viscosity_iterations": "mean CG iterations of the implicit viscosity per step (dfsph_iv)",
    "conformation_iterations": "mean BiCGSTAB iterations of the semi-implicit conformation update per step "
                               "(ours, ct_integrator: semi_implicit; 0 otherwise)",
    "conformation_residual": "largest final relative residual of that solve in the frame's steps",
    "kinetic_energy": "kinetic energy of the mixture motion Σ ½ m |v̄|², J (per unit depth in 2D; not the phases' "
                      "Σ V0 Σ_k ½ α_k ρ_k |v_k|² of the stability monitor's energy criterion)",
    "max_speed": "max |v̄|, m/s",
    "phase_volume": "(T, K) Σ_i V0 α_k,i per phase",
    "dt": "mean time step of the frame's steps, s",
    "dt_min": "smallest time step of the frame, s",
    "dt_limit": "index into the root attribute dt_limit_names of the limit that set dt_min (torchsph.schema.DT_LIMITS)",
    # batches with an emitter (torchsph.emitter) only:
    "fluid_particles": "fluid particles in the scene (the initial fluid and every emitted layer)",
    "emitted_volume": "(T, K) Σ V0 α_k over the particles emitted so far: phase_volume − emitted_volume is conserved",
}

#: The time-step limits the driver picks from (physics.md §B; torchsph.timestep): ``fixed`` is a fixed dt. New
#: limits are appended, so that the ``dt_limit`` indices of older files keep their meaning.
DT_LIMITS = ("fixed", "dt_max", "dt_min", "cfl", "force", "viscosity", "oldroyd_b", "euler_conformation", "beta",
             "diffusion", "iterations", "elastic")

def n_frames(t_end: float, frame_dt: float) -> int:
    """Frames of a run written every ``frame_dt`` from t = 0 to ``t_end`` (the first at t = 0)."""
    return int(math.floor(t_end / frame_dt + 1e-9)) + 1


def discretisation_attrs(layout) -> dict:
    """r, s, h and V0 of a batch as file attributes (``particle_radius``, ``spacing``,
    ``support_radius``, ``V0``)."""
    return {"particle_radius": 0.5 * layout.s, "spacing": layout.s, "support_radius": layout.h, "V0": layout.V0,
            "dt_limit_names": list(DT_LIMITS)}


def read_discretisation(*attr_sources) -> dict:
    """``particle_radius``, ``spacing``, ``support_radius`` and ``V0`` from the first of the given
    attribute mappings (root attrs, group attrs, dataset metadata) that carries them.

    Raises:
        ValueError: one line, if none carries ``particle_radius`` (a file this version did not write).
    """
    for a in attr_sources:
        if a is not None and "particle_radius" in a:
            r = float(a["particle_radius"])
            return {"particle_radius": r, "spacing": float(a.get("spacing", spacing(r))),
                    "support_radius": float(a.get("support_radius", support_radius(r))),
                    "V0": float(a["V0"]) if "V0" in a else None}
    raise ValueError("the file carries no particle_radius attribute (written by an older or foreign tool)")


def scene_attributes(scene) -> dict:
    """The flat attributes of a scene group: its resolved YAML (``config``, every parameter) and, for
    h5ls/ParaView users and loaders, each per-scene number of the config models as a scalar attribute
    (``material.*`` by its own name, phase densities ``rho_k`` and viscosities ``viscosity_k``), and
    ``viscosity_units``, how the scene's viscosity numbers read (``dynamic``: Pa s; ``kinematic``: m²/s)."""
    import yaml

    from .config import Material, scene_numbers

    a = {"name": scene.name, "method": scene.method, "particle_radius": scene.particle_radius,
         "domain_min": list(scene.domain.min), "domain_max": list(scene.domain.max),
         "gravity": list(scene.gravity), "periodic": [int(p) for p in scene.periodic], "seed": scene.seed,
         "config": yaml.safe_dump(scene.to_dict(), sort_keys=False),
         "viscosity_units": scene.material.viscosity_units}
    for k in scene_numbers(Material):
        a[k] = float(getattr(scene.material, k))
    for k, ph in enumerate(scene.phases):
        a[f"rho_{k}"] = float(ph.density)
        a[f"viscosity_{k}"] = float(ph.viscosity)
    return a


#: The per-scene numbers a dataset records for each trajectory and the surrogate conditions on
#: (group attributes written by :func:`scene_attributes`; plus ``rho_k`` per phase and ``particle_radius``).
DATASET_PARAMETERS = ("C_d0", "C_f", "beta0", "alpha0", "eta0", "eta_max", "relaxation_time")


def dataset_parameter_names(num_phases: int) -> list[str]:
    """``param_names`` of a dataset with ``num_phases`` phases (metadata.json)."""
    return list(DATASET_PARAMETERS) + [f"rho_{k}" for k in range(num_phases)] + ["particle_radius"]
