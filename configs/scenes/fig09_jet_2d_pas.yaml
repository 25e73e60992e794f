# Fig. 9 of Zhang, Shen et al. (SCA 2024) as a poured jet, 2D, at the Pa s reading (the variant of fig09_jet_2d.yaml);
# physics.md V5 (buckling of a viscous jet).
# The paper pours a jet of honey-like fluid onto the ground. Here an inflow emitter (torchsph/emitter.py)
# 4 cm wide (8 particles at s = 5 mm) 0.6 m above the floor pours the fluid of fig09_buckling_2d.yaml
# downwards at 0.5 m/s (a layer every 10 ms); the jet thins and speeds up under gravity (about 3.5 m/s at
# the floor) and piles up, folding sideways where it is viscous enough. The emitter sits 1 cm left of the
# tank's centre: the offset breaks the left-right symmetry that the jittered column of
# fig09_buckling_2d.yaml breaks with its 2 % jitter (emitted layers are exact lattices).
# Material and solver: the numbers of fig09_buckling_2d.yaml, with today's dynamic reading of the
# viscosities (material.viscosity_units: dynamic, the default): C_d0 = 0.85, lambda = 7.5 ms,
# alpha0 = 0.1, beta0 = 0.1, eta0 = 10, eta_max = 13, polymer fraction 0.9, rho = (900, 1000),
# eta_f = 0.02 Pa s, C_f = 0, Cross l = 0.5 s, N = 1 (docs/physics_decisions.md).
# Particles: at most 1208 fluid (151 layers by t_end; the emitter stops at 1.5 s), 488 boundary (tank).
#   torchsph run configs/scenes/fig09_jet_2d_pas.yaml --out fig09_jet.h5 --threads 1
#   torchsph run configs/scenes/fig09_jet_2d_pas.yaml --out jet_low.h5 --set particle_radius=0.005 --set t_end=0.6
#   torchsph render fig09_jet.h5 --out fig09_jet.png --color viscosity
name: jet
dim: 2
method: ours
particle_radius: 0.0025
dt: cfl
t_end: 1.6
frame_dt: 0.02
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [0.7, 0.8]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.02}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.85, C_f: 0.0, beta0: 0.1, alpha0: 0.1, eta0: 10.0, eta_max: 13.0,
           relaxation_time: 0.0075, cross_l: 0.5, cross_N: 1.0}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [0.6, 0.3], open_top: true}
  - {shape: emitter, name: nozzle, position: [0.29, 0.6], direction: [0.0, -1.0], width: 0.04, velocity: 0.5,
     alpha: [0.1, 0.9], start: 0.0, stop: 1.5}
fluids: []
