# Hydrostatic tank: water at rest in a closed-bottom tank must stay at rest (physics.md I2 family).
dim: 2
method: dfsph_ev
particle_radius: 0.01
dt: 0.002
t_end: 1.0
frame_dt: 0.05
domain: {min: [-0.1, -0.1], max: [0.5, 0.6]}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
viscosity: 2.0
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [0.4, 0.5], open_top: true}
fluids:
  - {shape: box, min: [0.0, 0.0], max: [0.4, 0.3]}
