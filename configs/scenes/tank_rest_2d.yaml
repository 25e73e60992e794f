# 2D tank at rest (issue 9, benchmarks/tank_at_rest.py): 0.5 m of water in a 0.8 m wide open tank,
# r = 1 cm (40 x 25 = 1000 fluid particles on the lattice, 2 wall layers), dt = 1 ms, 3 s.
# Water: rho = 1000 kg/m3, eta = 0.001 Pa s (nu = 1e-6 m2/s). Everything else at its default
# (dfsph_ev, lattice wall volumes V_b = V0, no settling). Hydrostatic water must stay at rest:
# the benchmark reports mean and max fluid speed at t = 0.5, 1, 2, 3 s against SPlisHSPlasH.
dim: 2
method: dfsph_ev
particle_radius: 0.01
dt: 0.001
t_end: 3.0
frame_dt: 0.01
domain: {min: [-0.1, -0.1], max: [0.9, 0.9]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 1000.0, viscosity: 0.001}
viscosity: 0.001
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [0.8, 0.8], open_top: true}
fluids:
  - {shape: box, min: [0.0, 0.0], max: [0.8, 0.5]}
