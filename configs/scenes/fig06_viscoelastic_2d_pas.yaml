# Fig. 6 of Zhang, Shen et al. (SCA 2024), 2D analogue; physics.md V4 (viscoelastic capacity).
# Seven pure-polymer bodies (alpha = (0, 1), alpha0 = 0 so eta_s = eta0 = eta_max and beta = 0; C_d0 = 1)
# released in their own open-top tank (1.2 m wide), one scene each, batched:
#   upper row (eta row):    diamonds with eta0 = eta_max = 1, 5, 15 Pa s at lambda = 0.05 s
#   lower row (lambda row): diamonds with lambda = 0.005, 0.05, 0.3 s at eta0 = eta_max = 5 Pa s
#   last: a small ball (radius 5 cm) with eta0 = eta_max = 15 Pa s, lambda = 0.3 s ("bouncing at high
#         viscoelasticity")
# A diamond is a rhombus 0.24 m wide and 0.36 m tall, released with its lower tip 2 cm above the floor, so
# that it collapses and spreads under its own weight (dropped from 0.3 m, every diamond splashes flat on
# impact, eta = 15 Pa s included: Re = rho V L/eta = 38); the ball is dropped from 0.2 m.
# Parameters from the paper (Sec. 6, Fig. 6 text): alpha0 = 0, C_d0 = 1, eta0 = eta_max in [1, 15],
# lambda in [0.005, 0.3], fixed dt = 1.5 ms. Not given there, chosen here: the lambda of the eta row
# (0.05 s, mid-range), the eta of the lambda row (5 Pa s), the ball's (15 Pa s, 0.3 s), sizes and drop
# height, rho = 1000 for both phases, eta_f = 0.02 Pa s (Table 1's upper end: the solver warns below
# 1e-3 x eta0, physics.md §3.3b). With stress_time_scale = lambda (default) the
# modulus is G = eta/lambda, so at equal eta a larger lambda is *softer* but remembers longer; with
# --set material.stress_time_scale=0.001 (VT-code's x1000) G = eta/0.001 for every lambda.
# Stepping (docs/physics_decisions.md §4.2): dt: cfl and ct_integrator: split_exact, not the paper's fixed
# 1.5 ms and explicit Euler for C: with Euler the impact drives 5 of the 7 conformation tensors non-SPD
# (the safeguard clamps them and the library freezes the scene at 0.14-0.37 s, at 1.5 ms and with cfl);
# with split_exact at 1.5 ms eta1 and lambda0.3 still compress past max phi 1.1 at 0.30 s. With both,
# all seven run to 2.4 s ok (1061 steps). The paper's stepping: --set dt=0.0015 and ct_integrator euler.
# Particles: 6 x 432 (diamonds) + 60 (ball) fluid at s = 1 cm; 7 x 488 tank particles.
# Run time on the shared 2-core machine (--threads 1): about 1 min.
#   torchsph run configs/scenes/fig06_viscoelastic_2d.yaml --out fig06.h5 --threads 1
#   torchsph render fig06.h5 --out fig06.png --color viscosity
scenes:
  - &body
    name: eta1
    dim: 2
    method: ours
    particle_radius: 0.005
    dt: cfl   # the paper: fixed 1.5 ms (see the header)
    t_end: 2.4
    frame_dt: 0.03
    gravity: [0.0, -9.81]
    domain: {min: [-0.1, -0.1], max: [1.3, 1.5]}
    solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
    phases:
      - {name: water, density: 1000.0, viscosity: 0.02}
      - {name: polymer, density: 1000.0, viscosity: 1.0}
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 1.0, eta_max: 1.0, relaxation_time: 0.05, ct_integrator: split_exact}
    boundaries:
      - {shape: box, min: [0.0, 0.0], max: [1.2, 0.6], open_top: true}
    fluids:
      - {shape: polygon, name: diamond, vertices: [[0.6, 0.02], [0.72, 0.2], [0.6, 0.38], [0.48, 0.2]], alpha: [0.0, 1.0]}
  - <<: *body
    name: eta5
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 5.0, eta_max: 5.0, relaxation_time: 0.05, ct_integrator: split_exact}
  - <<: *body
    name: eta15
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 15.0, eta_max: 15.0, relaxation_time: 0.05, ct_integrator: split_exact}
  - <<: *body
    name: lambda0.005
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 5.0, eta_max: 5.0, relaxation_time: 0.005, ct_integrator: split_exact}
  - <<: *body
    name: lambda0.05
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 5.0, eta_max: 5.0, relaxation_time: 0.05, ct_integrator: split_exact}
  - <<: *body
    name: lambda0.3
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 5.0, eta_max: 5.0, relaxation_time: 0.3, ct_integrator: split_exact}
  - <<: *body
    name: ball
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 15.0, eta_max: 15.0, relaxation_time: 0.3, ct_integrator: split_exact}
    fluids:
      - {shape: sphere, name: ball, center: [0.6, 0.25], radius: 0.05, alpha: [0.0, 1.0]}
