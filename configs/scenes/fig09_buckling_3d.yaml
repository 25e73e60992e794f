# Fig. 9 of Zhang, Shen et al. (SCA 2024), 3D; physics.md V5 (buckling / coiling). For a GPU.
# As fig09_buckling_2d.yaml (read its header for the parameter sources and the choice of a released
# column instead of a jet: the scene format has no emitter): a 4 cm x 4 cm x 1.3 m column of alpha2 = 0.9
# polymer mixture, released from rest with its foot 0.1 m above the floor, coils/folds on the floor.
# C_d0 = 0.85, lambda = 7.5 ms, alpha0 = 0.1, beta0 = 0.1, eta0 = 10, eta_max = 13 (paper); rho = (900, 1000),
# eta_f = 0.02, Cross l = 0.5 s, N = 1; a 2 % position jitter breaks the symmetry.
# Particles: 16 x 520 x 16 = 133120 fluid (s = 2.5 mm; the paper: 158k incl. its donut), 147872 floor and
# wall particles. Smoke-tested here only (--set t_end=0.0008).
#   torchsph run configs/scenes/fig09_buckling_3d.yaml --out fig09_3d.h5 --device cuda
name: buckling3d
dim: 3
method: ours
particle_radius: 0.00125
dt: 0.0002
t_end: 1.6
frame_dt: 0.02
gravity: [0.0, -9.81, 0.0]
domain: {min: [-0.05, -0.05, -0.05], max: [0.55, 1.6, 0.55]}
jitter: 0.02
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.02}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.85, C_f: 0.0, beta0: 0.1, alpha0: 0.1, eta0: 10.0, eta_max: 13.0,
           relaxation_time: 0.0075, cross_l: 0.5, cross_N: 1.0}
boundaries:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.5, 0.1, 0.5], open_top: true}
fluids:
  - {shape: box, name: jet, min: [0.23, 0.1, 0.23], max: [0.27, 1.4, 0.27], alpha: [0.1, 0.9]}
