# 2D dam break (Martin & Moyce 1952 geometry family): a 0.6 x 0.6 m water column collapses in a
# 1.6 m wide open-top tank with 1.6 m walls. Single-phase DFSPH with explicit viscosity (the paper's DFSPH_ev).
# The same file is embedded in the package as the default of `torchsph demo`.
dim: 2
method: dfsph_ev
particle_radius: 0.01        # spacing 0.02 m, support 0.04 m: ~900 fluid particles
dt: 0.001
t_end: 1.5
frame_dt: 0.02
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [1.7, 2.5]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
viscosity: 0.01
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [1.6, 1.6], open_top: true}   # walls taller than the run-up
fluids:
  - {shape: box, min: [0.0, 0.0], max: [0.6, 0.6], velocity: [0.0, 0.0]}
