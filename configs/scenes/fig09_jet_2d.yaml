# Fig. 9 of Zhang, Shen et al. (SCA 2024) as a poured jet, 2D, at the paper's reading: every viscosity number
# as nu in m^2/s (material.viscosity_units: kinematic, eta_dyn = rho nu); physics.md V5 (buckling of a viscous jet).
# An inflow emitter (torchsph/emitter.py) 0.4 m wide, 3 m above the floor of an open tank (H/d = 7.5), feeds at
# 0.5 m/s a column of the same fluid that stands from the floor to the nozzle at t = 0 (moving at 0.5 m/s): at
# this viscosity a free jet is not an option in SPH. Released from the nozzle it falls freely and tears into layers
# (a pressure that is clamped at 0 gives no lateral contraction; layers stretched apart by more than the support
# radius stop interacting: measured, docs/physics_decisions.md §10), so the jet starts as the stagnant column
# that a viscous jet forms under its nozzle, and buckles under the feed. The emitter's nozzle (nozzle_length,
# 1.5 support radii by default) holds the fluid leaving it at the emitter's velocity. The emitter sits 4 cm (2 s)
# left of the tank's centre: emitted layers are exact lattices, and the offset breaks the left-right symmetry.
# Why this s: Fig. 9 makes no time-step statement, so s is free (A6's s = 8 cm comes from Figs. 6 and 11); the
# jet keeps 20 particles across at s = 2 cm (at s = 8 cm, fig09_buckling_2d.yaml's column is 8 across).
# The dimensionless groups at this size (Re, El, De, t_v, dt limits):
#   python benchmarks/paper/figure_scales.py configs/scenes/fig09_jet_2d.yaml
# Material and solver: the numbers of fig09_buckling_2d.yaml (paper Sec. 6, buckling paragraph): C_d0 = 0.85,
# lambda = 7.5 ms, alpha0 = 0.1, beta0 = 0.1, eta0 = 10, eta_max = 13, polymer fraction 0.9; not given, chosen
# there: rho = (900, 1000), eta_f = 0.02, polymer phase 1, C_f = 0, Cross l = 2 s (the paper reading's,
# docs/physics_decisions.md §10), N = 1; ct_integrator: semi_implicit (G = c rho nu / lambda ~ 1.7e6 Pa: the
# explicit update's elastic limit is ~0.16 ms at this s). The emitter stops at t_end (stop: so that
# `torchsph run --resume` can go on to a later t_end).
# The Pa s reading at s = 5 mm is the variant fig09_jet_2d_pas.yaml.
# Particles: 2980 fluid at t = 0 and 4000 more emitted by t_end; ~1300 boundary. About an hour on one shared core.
#   torchsph run configs/scenes/fig09_jet_2d.yaml --out fig09_jet.h5 --threads 1
#   torchsph render fig09_jet.h5 --out fig09_jet.png --color alpha
name: jet
dim: 2
method: ours
particle_radius: 0.01
dt: cfl
t_end: 8.0
frame_dt: 0.04
gravity: [0.0, -9.81]
domain: {min: [-0.4, -0.4], max: [8.4, 5.0]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.02}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.85, C_f: 0.0, beta0: 0.1, alpha0: 0.1, eta0: 10.0, eta_max: 13.0,
           relaxation_time: 0.0075, cross_l: 2.0, cross_N: 1.0, viscosity_units: kinematic,
           ct_integrator: semi_implicit}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [8.0, 1.0], open_top: true}
  - {shape: emitter, name: nozzle, position: [3.96, 3.0], direction: [0.0, -1.0], width: 0.4, velocity: 0.5,
     alpha: [0.1, 0.9], start: 0.0, stop: 8.0}
fluids:
  - {shape: box, name: jet, min: [3.76, 0.0], max: [4.16, 2.98], velocity: [0.0, -0.5], alpha: [0.1, 0.9]}
