# Smoke sweep: a few small 2D trajectories over >= 3 mixtures, for the tests and a first look
# (~10 s on 2 CPU cores). A polymer-rich column collapses into a water block in a
# small open tank; the column's polymer fraction is sampled (Sobol), the water block's comes from a
# grid, one test trajectory uses a held-out mixture range. r = 0.02 → ~100-150 fluid and ~120 wall particles.
name: smoke
seed: 0
batch_size: 4
sampler: sobol
splits: {train: 4, valid: 1, test: 2}
unstable: {policy: redraw, max_redraws: 2, max_capped_steps: 50}
connectivity_radius: 3.0          # default_connectivity_radius = 3 r = 1.5 spacings (LagrangeBench: ~1.45)
scene:
  dim: 2
  method: ours
  particle_radius: 0.02
  dt: 0.002
  t_end: 0.5
  frame_dt: 0.02
  gravity: [0.0, -9.81]
  domain: {min: [-0.16, -0.16], max: [0.96, 0.92]}
  solver: {max_volume_error: 1.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 50}
  phases:
    - {name: water, density: 1000.0, viscosity: 0.01}
    - {name: polymer, density: 1000.0, viscosity: 1.0}
  viscosity: 0.05
  boundaries:
    - {shape: box, min: [0.0, 0.0], max: [0.8, 0.6], open_top: true}
  fluids:
    - {shape: box, min: [0.0, 0.0], max: [0.28, 0.48], alpha: [0.5, 0.5]}
    - {shape: box, min: [0.52, 0.0], max: [0.8, 0.16], alpha: [1.0, 0.0]}
alpha:
  - {body: 0, phase: 1, low: 0.0, high: 1.0}
  - {body: 1, phase: 1, values: [0.0, 0.3]}
params:
  C_d0: {low: 0.4, high: 0.8}
  eta0: {low: 2.0, high: 8.0, log: true}
geometry:
  - {body: 0, size: [{low: 0.2, high: 0.32}, {low: 0.4, high: 0.52}]}
held_out:
  num_test: 1
  alpha:
    - {body: 0, low: 0.45, high: 0.55}
