# Fig. 10 of Zhang, Shen et al. (SCA 2024), 3D at the paper's size; physics.md V2. For a GPU.
# As fig10_bonding_2d.yaml (read its header for the parameter sources and the IMM / network-off variants:
# --set method=imm, --set material.dynamic_drag=false): a closed-bottom box of 50 x 40 x 50 particles
# (0.5 m x 0.4 m x 0.5 m) of the uniform mixture alpha = (0.3, 0.7), C_d0 = 0.3, C_f = 0.0005, lambda = 4 ms,
# alpha0 = 0, eta0 = eta_max = 1 Pa s, T = 5 s; two scenes, rho = (900, 1000) and (1000, 1500).
# Particles: 2 x 100000 fluid (s = 1 cm; the paper: 98k), 53264 boundary in all. Smoke-tested here only.
#   torchsph run configs/scenes/fig10_bonding_3d.yaml --out fig10_3d.h5 --device cuda
scenes:
  - &mix
    name: rho900-1000
    dim: 3
    method: ours
    particle_radius: 0.005
    dt: 0.001
    t_end: 5.0
    frame_dt: 0.05
    gravity: [0.0, -9.81, 0.0]
    domain: {min: [-0.1, -0.1, -0.1], max: [0.6, 1.0, 0.6]}
    solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
    phases:
      - {name: water, density: 900.0, viscosity: 0.01}
      - {name: polymer, density: 1000.0, viscosity: 1.0}
    material: {C_d0: 0.3, C_f: 0.0005, beta0: 0.0, alpha0: 0.0, eta0: 1.0, eta_max: 1.0, relaxation_time: 0.004}
    boundaries:
      - {shape: box, min: [0.0, 0.0, 0.0], max: [0.5, 0.5, 0.5], open_top: true}
    fluids:
      - {shape: box, name: mixture, min: [0.0, 0.0, 0.0], max: [0.5, 0.4, 0.5], alpha: [0.3, 0.7]}
  - <<: *mix
    name: rho1000-1500
    phases:
      - {name: water, density: 1000.0, viscosity: 0.01}
      - {name: polymer, density: 1500.0, viscosity: 1.0}
