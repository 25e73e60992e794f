# Fig. 6 of Zhang, Shen et al. (SCA 2024), 3D at about the paper's size; physics.md V4. For a GPU.
# As fig06_viscoelastic_2d.yaml (read its header for the parameter sources), in 3D: seven pure-polymer
# bodies (alpha0 = 0, C_d0 = 1; dt: cfl and split_exact as in 2D), each in its own 0.9 m x 0.9 m open-top tank:
#   eta row: diamonds eta0 = eta_max = 1, 5, 15 Pa s at lambda = 0.05 s;
#   lambda row: diamonds lambda = 0.005, 0.05, 0.3 s at eta = 5 Pa s;  ball: eta = 15, lambda = 0.3, r = 5 cm.
# The scene format has no 3D polygon, so a diamond (octahedron 0.24 m wide, 0.36 m tall, lower tip 2 cm
# above the floor) is built from 12 stacked square slabs (3 cm each) whose half-width follows the
# octahedron at the slab's mid-height: a stepped bipyramid.
# Particles: 6 x 54912 (diamonds) + ball = 333016 fluid at s = 5 mm (the paper: 281k); 1.39M tank
# particles in all (7 tanks). Builds on the 2-core CPU in 14 s with 0.7 GB peak; stepping it is GPU work.
#   torchsph run configs/scenes/fig06_viscoelastic_3d.yaml --out fig06_3d.h5 --device cuda
scenes:
  - &body
    name: eta1
    dim: 3
    method: ours
    particle_radius: 0.0025
    dt: cfl   # the paper: fixed 1.5 ms (see the header)
    t_end: 2.4
    frame_dt: 0.03
    gravity: [0.0, -9.81, 0.0]
    domain: {min: [-0.1, -0.1, -0.1], max: [1.0, 3.0, 1.0]}
    solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
    phases:
      - {name: water, density: 1000.0, viscosity: 0.02}
      - {name: polymer, density: 1000.0, viscosity: 1.0}
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.0, alpha0: 0.0, eta0: 1.0, eta_max: 1.0, relaxation_time: 0.05, ct_integrator: split_exact}
    boundaries:
      - {shape: box, min: [0.0, 0.0, 0.0], max: [0.9, 0.45, 0.9], open_top: true}
    fluids:
      - {shape: box, name: diamond, min: [0.4400, 0.0200, 0.4400], max: [0.4600, 0.0500, 0.4600], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.4200, 0.0500, 0.4200], max: [0.4800, 0.0800, 0.4800], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.4000, 0.0800, 0.4000], max: [0.5000, 0.1100, 0.5000], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.3800, 0.1100, 0.3800], max: [0.5200, 0.1400, 0.5200], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.3600, 0.1400, 0.3600], max: [0.5400, 0.1700, 0.5400], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.3400, 0.1700, 0.3400], max: [0.5600, 0.2000, 0.5600], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.3400, 0.2000, 0.3400], max: [0.5600, 0.2300, 0.5600], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.3600, 0.2300, 0.3600], max: [0.5400, 0.2600, 0.5400], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.3800, 0.2600, 0.3800], max: [0.5200, 0.2900, 0.5200], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.4000, 0.2900, 0.4000], max: [0.5000, 0.3200, 0.5000], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.4200, 0.3200, 0.4200], max: [0.4800, 0.3500, 0.4800], alpha: [0.0, 1.0]}
      - {shape: box, name: diamond, min: [0.4400, 0.3500, 0.4400], max: [0.4600, 0.3800, 0.4600], alpha: [0.0, 1.0]}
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
      - {shape: sphere, name: ball, center: [0.45, 0.25, 0.45], radius: 0.05, alpha: [0.0, 1.0]}
