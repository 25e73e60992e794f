# Fig. 11 / Table 4 of Zhang, Shen et al. (SCA 2024), 3D at the paper's size; physics.md V3. For a GPU.
# As fig11_stirring_2d.yaml (read its header for the parameter sources; IMM: --set method=imm
# --set dt=0.0001): an open-top tank 0.6 m x 0.5 m (high) x 0.6 m filled to 0.3 m, water (0.01 Pa s) in the
# half x < 0.3, polymer (10 Pa s) in x > 0.3, and a four-blade fan (two crossed 0.30 m x 0.04 m x 0.04 m bars,
# lattice-sampled plates) turning at 10 rad/s about the vertical axis through (0.3, 0.12, 0.3); ours at 1 ms.
# The scene format has no 3D polygon, so the fluid is tiled by ten boxes around a 0.32 m x 0.06 m x 0.32 m
# notch that holds the fan (the fluid fills it within the first steps).
# Particles: 270837 fluid (s = 7 mm; the paper: 332k, Table 4: 318k), 56213 tank + fan particles.
# Builds on the 2-core CPU in 11 s with 0.8 GB peak (docs/physics_decisions.md Sec. 3 item 5).
#   torchsph run configs/scenes/fig11_stirring_3d.yaml --out fig11_3d.h5 --device cuda
name: stirring3d
dim: 3
method: ours
particle_radius: 0.0035
dt: 0.001
t_end: 3.0
frame_dt: 0.02
gravity: [0.0, -9.81, 0.0]
domain: {min: [-0.1, -0.1, -0.1], max: [0.7, 2.0, 0.7]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
  - {name: polymer, density: 1000.0, viscosity: 10.0}
material: {C_d0: 0.6, C_f: 0.015, beta0: 0.0, alpha0: 0.0, eta0: 10.0, eta_max: 10.0, relaxation_time: 0.006}
boundaries:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.6, 0.5, 0.6], open_top: true}
  - {shape: plate, name: blade_x, center: [0.3, 0.12, 0.3], size: [0.3, 0.04, 0.04], angle_deg: 0.0,
     motion: {rotate: {center: [0.3, 0.12, 0.3], omega: 10.0, axis: [0.0, 1.0, 0.0]}}}
  - {shape: plate, name: blade_z, center: [0.3, 0.12, 0.3], size: [0.04, 0.04, 0.3], angle_deg: 0.0,
     motion: {rotate: {center: [0.3, 0.12, 0.3], omega: 10.0, axis: [0.0, 1.0, 0.0]}}}
fluids:
  - {shape: box, name: water, min: [0.0, 0.0, 0.0], max: [0.3, 0.09, 0.6], alpha: [1.0, 0.0]}
  - {shape: box, name: polymer, min: [0.3, 0.0, 0.0], max: [0.6, 0.09, 0.6], alpha: [0.0, 1.0]}
  - {shape: box, name: water, min: [0.0, 0.15, 0.0], max: [0.3, 0.3, 0.6], alpha: [1.0, 0.0]}
  - {shape: box, name: polymer, min: [0.3, 0.15, 0.0], max: [0.6, 0.3, 0.6], alpha: [0.0, 1.0]}
  - {shape: box, name: water, min: [0.0, 0.09, 0.0], max: [0.14, 0.15, 0.6], alpha: [1.0, 0.0]}
  - {shape: box, name: polymer, min: [0.46, 0.09, 0.0], max: [0.6, 0.15, 0.6], alpha: [0.0, 1.0]}
  - {shape: box, name: water, min: [0.14, 0.09, 0.0], max: [0.3, 0.15, 0.14], alpha: [1.0, 0.0]}
  - {shape: box, name: water, min: [0.14, 0.09, 0.46], max: [0.3, 0.15, 0.6], alpha: [1.0, 0.0]}
  - {shape: box, name: polymer, min: [0.3, 0.09, 0.0], max: [0.46, 0.15, 0.14], alpha: [0.0, 1.0]}
  - {shape: box, name: polymer, min: [0.3, 0.09, 0.46], max: [0.46, 0.15, 0.6], alpha: [0.0, 1.0]}
