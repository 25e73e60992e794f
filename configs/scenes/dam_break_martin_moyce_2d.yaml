# Martin & Moyce (1952) dam break, n^2 = 2 (benchmarks/dam_break_front.py): a water column a = 0.25 m
# wide and n^2 a = 0.5 m high collapses in a 1.0 m wide, 0.6 m high open tank. The surge front
# x_front = max x of the fluid particles is compared with the experiment as Z = x_front/a against
# T = t sqrt(2g/a) for T <= 3 (the front reaches the far wall at Z = 4). The domain reaches y = 1.6
# so that the splash up the far wall stays inside. Water: rho = 1000 kg/m3, eta = 0.001 Pa s;
# adaptive dt (dt: cfl) and every other key at its default. The benchmark sets particle_radius
# (5 mm here: 25 x 50 = 1250 fluid particles).
dim: 2
method: dfsph_ev
particle_radius: 0.005
dt: cfl
t_end: 0.36
frame_dt: 0.005
domain: {min: [-0.1, -0.1], max: [1.1, 1.6]}
phases:
  - {name: water, density: 1000.0, viscosity: 0.001}
viscosity: 0.001
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [1.0, 0.6], open_top: true}
fluids:
  - {shape: box, min: [0.0, 0.0], max: [0.25, 0.5]}
