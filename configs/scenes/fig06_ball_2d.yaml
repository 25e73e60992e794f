# Fig. 6's "small ball" at the paper's reading (every viscosity number as nu in m^2/s, viscosity_units:
# kinematic), at s = 1 cm: a ball of radius 0.1 m (20 particles across), eta0 = eta_max = 15 m^2/s,
# lambda = 0.3 s (the top of the paper's Fig. 6 ranges), pure polymer (alpha = (0, 1), alpha0 = 0, C_d0 = 1),
# dropped with its lowest point 0.2 m above the floor of a 1.2 m open-top tank.
# Why its own file and this s: the paper runs every Fig. 6 body at a fixed 1.5 ms "except for the small ball
# scenario", so the ball has no time-step statement of its own, and its elasticity number El = G/(rho g D)
# (G = rho nu / lambda = 5e4 Pa) falls as 1/D: at the s = 8 cm of configs/scenes/fig06_viscoelastic_2d.yaml a
# ball of 20 particles across is 1.6 m wide, El = 3.2, and it splats (docs/physics_decisions.md §10); here
# D = 0.2 m, El = 25, De = lambda U / D = 3. The solvent eta_f = 0.02 m^2/s as in the other Fig. 6 bodies.
# Stepping: dt: cfl with the stretched-state elastic limit (physics.md §B.3b) and ct_integrator: split_exact.
# material.artificial_stress: true (Gray, Monaghan & Swift 2001; physics.md §1.2): without it the ball bounces
# (centroid rise 0.33 of its fall) but the stretched contact patch breaks up in the tensile instability and the
# run ends unstable (speed) at 0.28 s; with it the ball bounces three times in 0.8 s and stays ok (rise 0.45,
# lift 8 spacings; docs/physics_decisions.md §10). The library default stays off (physics_decisions §9).
#   torchsph run configs/scenes/fig06_ball_2d.yaml --out ball.h5 --threads 1
name: ball
dim: 2
method: ours
particle_radius: 0.005
dt: cfl
t_end: 0.8
frame_dt: 0.01
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [1.3, 1.5]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 1000.0, viscosity: 0.02}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 15.0, eta_max: 15.0, relaxation_time: 0.3,
           ct_integrator: split_exact, viscosity_units: kinematic, artificial_stress: true}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [1.2, 0.6], open_top: true}
fluids:
  - {shape: sphere, name: ball, center: [0.6, 0.3], radius: 0.1, alpha: [0.0, 1.0]}
