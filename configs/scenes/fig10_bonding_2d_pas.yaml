# Fig. 10 of Zhang, Shen et al. (SCA 2024), 2D analogue; physics.md V2 (bonding network blocks separation).
# A closed-bottom box 0.5 m x 0.4 m (50 x 40 particles, the paper's 50 x 40 x 50 in 2D) filled with a
# uniform mixture alpha = (0.3, 0.7) of a light and a heavy phase, left to separate under gravity for 5 s.
# Two scenes: rho = (900, 1000) kg/m^3 (VT-code default, physics.md §6) and rho = (1000, 1500)
# (physics.md V2's second density pair).
# Parameters (paper Sec. 6, bonding paragraph): alpha = (0.3, 0.7), C_d0 = 0.3, C_f = 0.0005, lambda = 4 ms,
# alpha0 = 0, eta0 = eta_max = 1 Pa s; eta_f = 0.01 Pa s (not given).
# This file is "ours" (right half of Fig. 10: bonding network, normalised, physics.md A12). The left half of
# Fig. 10, the IMM with constant C_d = 0.3 and phase viscosities (0.01, 1) Pa s, is the same file with
#   --set method=imm
# and ours with the network off (constant C_d = C_d0) is --set material.dynamic_drag=false; the literal
# (unnormalised) network is --set material.bond_normalise=false.
# Particles: 2 x 2000 fluid (s = 1 cm), 2 x 308 boundary.
# Run time on the shared 2-core machine (--threads 1): about 4 min.
#   torchsph run configs/scenes/fig10_bonding_2d.yaml --out fig10.h5 --threads 1
#   torchsph render fig10.h5 --out fig10.png --color alpha
scenes:
  - &mix
    name: rho900-1000
    dim: 2
    method: ours
    particle_radius: 0.005
    dt: 0.001
    t_end: 5.0
    frame_dt: 0.05
    gravity: [0.0, -9.81]
    domain: {min: [-0.1, -0.1], max: [0.6, 1.0]}
    solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
    phases:
      - {name: water, density: 900.0, viscosity: 0.01}
      - {name: polymer, density: 1000.0, viscosity: 1.0}
    material: {C_d0: 0.3, C_f: 0.0005, beta0: 0.0, alpha0: 0.0, eta0: 1.0, eta_max: 1.0, relaxation_time: 0.004}
    boundaries:
      - {shape: box, min: [0.0, 0.0], max: [0.5, 0.5], open_top: true}
    fluids:
      - {shape: box, name: mixture, min: [0.0, 0.0], max: [0.5, 0.4], alpha: [0.3, 0.7]}
  - <<: *mix
    name: rho1000-1500
    phases:
      - {name: water, density: 1000.0, viscosity: 0.01}
      - {name: polymer, density: 1500.0, viscosity: 1.0}
