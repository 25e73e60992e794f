# Fig. 12 of Zhang, Shen et al. (SCA 2024), 2D analogue; physics.md V6 ("mix into cement").
# A column of pure water (left, 0.2 m x 0.5 m) and a column of pure polymer ("sediment", right,
# 0.4 m x 0.5 m: water : polymer = 1 : 2 by volume) collapse into a 1 m wide open-top tank, where a paddle
# (a 0.24 m x 0.03 m bar, Akinci volumes) turning at 6 rad/s about (0.4, 0.15) stirs them together; T = 4 s.
# Parameters (paper Sec. 6, cement paragraph; physics.md §6): C_d0 = 0.4, C_f = 0.015, lambda = 6 ms,
# alpha0 = 0.65, beta0 = 0.2, eta0 = 6, eta_max = 13, volume ratio 1 : 2. Not given, chosen here:
# geometry, the paddle, rho = (900, 1000) (physics.md §6 default), eta_f = 0.01 Pa s, Cross l = 0.5 s,
# N = 1 (docs/physics_decisions.md). Pure polymer has kappa clamped at 0.05^-1.2 = 36.4 (physics.md A13), so
# eta_s blends from eta_max = 13 Pa s at rest to kappa*eta0 = 218 Pa s under shear; the fully mixed
# state alpha2 = 2/3 sits just above alpha0 (eta_s 22.0 at rest -> 22.4 Pa s).
# Particles: 3000 fluid (s = 1 cm), 600 tank + paddle particles.
# Run time on the shared 2-core machine (--threads 1): about 2 min.
#   torchsph run configs/scenes/fig12_cement_2d.yaml --out fig12.h5 --threads 1
#   torchsph render fig12.h5 --out fig12.png --color alpha
name: cement
dim: 2
method: ours
particle_radius: 0.005
dt: cfl  # adaptive: at the fixed 0.001 s the impact compressed beyond the 0.1 volume criterion (docs/physics_decisions.md §4)
t_end: 4.0
frame_dt: 0.02
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [1.1, 2.0]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.01}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.4, C_f: 0.015, beta0: 0.2, alpha0: 0.65, eta0: 6.0, eta_max: 13.0,
           relaxation_time: 0.006, cross_l: 0.5, cross_N: 1.0}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [1.0, 0.8], open_top: true}
  - shape: polygon
    name: paddle
    vertices: [[0.28, 0.135], [0.52, 0.135], [0.52, 0.165], [0.28, 0.165]]
    motion: {rotate: {center: [0.4, 0.15], omega: 6.0, start: 0.3, stop: 2.5}}  # t_s = 2.5 s: then 1.5 s at rest
fluids:
  - {shape: box, name: water, min: [0.0, 0.0], max: [0.2, 0.5], alpha: [1.0, 0.0]}
  - {shape: box, name: polymer, min: [0.6, 0.0], max: [1.0, 0.5], alpha: [0.0, 1.0]}
