# Embedded scene of the main job (`make demo`): the paper's method on a 2D mixing scene in the
# spirit of Figs. 1 and 12 — a polymer-rich column (α_polymer = 0.8, thickening: α2 > α0)
# collapses into a shallow water pool; the mixture model transports the phases (drift + diffusion),
# the bonding network raises C_d where polymer gathers. Material numbers of Fig. 1 (physics.md §6).
dim: 2
method: ours
particle_radius: 0.01
dt: 0.001
t_end: 1.5
frame_dt: 0.02
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [1.1, 1.6]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
  - {name: polymer, density: 1100.0, viscosity: 1.0}
material: {C_d0: 0.6, C_f: 0.015, beta0: 0.25, alpha0: 0.55, eta0: 6.0, eta_max: 10.0, relaxation_time: 0.006}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [1.0, 1.2], open_top: true}
fluids:
  - {shape: box, min: [0.0, 0.0], max: [0.3, 0.5], alpha: [0.2, 0.8]}
  - {shape: box, min: [0.4, 0.0], max: [1.0, 0.12], alpha: [1.0, 0.0]}
