# 3D dam break: a 0.4 x 0.4 x 0.3 m column in a 1.0 x 0.8 x 0.3 m open-top tank (DFSPH_ev).
# ~8k fluid particles at r = 0.01; sized for a GPU or a patient CPU.
dim: 3
method: dfsph_ev
particle_radius: 0.01
dt: 0.001
t_end: 1.0
frame_dt: 0.02
gravity: [0.0, -9.81, 0.0]
domain: {min: [-0.1, -0.1, -0.1], max: [1.1, 1.0, 0.4]}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
viscosity: 0.01
boundaries:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.8, 0.3], open_top: true}
fluids:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.4, 0.4, 0.3]}
