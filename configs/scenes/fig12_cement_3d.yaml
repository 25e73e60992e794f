# Fig. 12 of Zhang, Shen et al. (SCA 2024), 3D at the paper's size; physics.md V6. For a GPU.
# As fig12_cement_2d.yaml (read its header for the parameter sources): a pure-water column
# (0.2 m x 0.5 m x 0.4 m, left) and a pure-polymer column (0.4 m x 0.5 m x 0.4 m, right; 1 : 2 by volume)
# collapse into a 1.0 m x 0.8 m x 0.4 m open-top tank, where a mixer (two crossed 0.24 m x 0.03 m x 0.03 m
# bars turning at 6 rad/s about the vertical axis through (0.4, 0.12, 0.2), from t = 0.3 s) stirs them.
# C_d0 = 0.4, C_f = 0.015, lambda = 6 ms, alpha0 = 0.65, beta0 = 0.2, eta0 = 6, eta_max = 13 (paper);
# rho = (900, 1000), eta_f = 0.01, Cross l = 0.5 s, N = 1.
# Particles: 150930 fluid (s = 9 mm; the paper: 150k), 67494 tank + mixer particles. Smoke-tested here only.
#   torchsph run configs/scenes/fig12_cement_3d.yaml --out fig12_3d.h5 --device cuda
name: cement3d
dim: 3
method: ours
particle_radius: 0.0045
dt: 0.001
t_end: 4.0
frame_dt: 0.02
gravity: [0.0, -9.81, 0.0]
domain: {min: [-0.1, -0.1, -0.1], max: [1.1, 2.0, 0.5]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.01}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.4, C_f: 0.015, beta0: 0.2, alpha0: 0.65, eta0: 6.0, eta_max: 13.0,
           relaxation_time: 0.006, cross_l: 0.5, cross_N: 1.0}
boundaries:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.8, 0.4], open_top: true}
  - {shape: plate, name: blade_x, center: [0.4, 0.12, 0.2], size: [0.24, 0.03, 0.03], angle_deg: 0.0,
     motion: {rotate: {center: [0.4, 0.12, 0.2], omega: 6.0, axis: [0.0, 1.0, 0.0], start: 0.3}}}
  - {shape: plate, name: blade_z, center: [0.4, 0.12, 0.2], size: [0.03, 0.03, 0.24], angle_deg: 0.0,
     motion: {rotate: {center: [0.4, 0.12, 0.2], omega: 6.0, axis: [0.0, 1.0, 0.0], start: 0.3}}}
fluids:
  - {shape: box, name: water, min: [0.0, 0.0, 0.0], max: [0.2, 0.5, 0.4], alpha: [1.0, 0.0]}
  - {shape: box, name: polymer, min: [0.6, 0.0, 0.0], max: [1.0, 0.5, 0.4], alpha: [0.0, 1.0]}
