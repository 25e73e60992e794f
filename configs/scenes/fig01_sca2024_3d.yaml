# Fig. 1 of Zhang, Shen et al. (SCA 2024), 3D; physics.md V6. For a GPU.
# The seven letters "S C A 2 0 2 4" lie flat on a no-slip floor (0.6 m cap height along z, 0.4 m wide,
# 0.12 m strokes, 8 cm thick) and a fork with four vertical tines (2 cm x 0.3 m x 2 cm plates, 12 cm apart)
# sweeps through them along +x at 1 m/s from t = 0.2 s. Material and per-glyph alpha2 as in
# fig01_sca2024_2d.yaml (paper Sec. 6: C_d0 = 0.6, C_f = 0.015, lambda = 6 ms, alpha0 = 0.55,
# beta0 = 0.25, eta0 = 6, eta_max = 10; S 0.9, C 0.7, A 0.6, 2 0.5, 0 0.4, 2 0.3, 4 0.1; not in the paper:
# rho = (900, 1000), eta_f = 0.01, Cross l = 0.5 s, N = 1).
# The scene format's text shape is 2D only, so each glyph is a block letter of 3-5 boxes in a
# seven-segment layout (generated once; body names carry the glyph).
# Particles: 740352 fluid at s = 5 mm (768000 sampled; where glyph boxes overlap the earlier box keeps
# its particles; the paper: 2.06M, s = 3.6 mm would give ~2.1M), 704992 floor, wall and tine particles.
# Builds on the 2-core CPU in 59 s with 2.1 GB peak (docs/physics_decisions.md Sec. 3 item 5); stepping
# it is GPU work.
#   torchsph run configs/scenes/fig01_sca2024_3d.yaml --out fig01_3d.h5 --device cuda
name: sca2024_3d
dim: 3
method: ours
particle_radius: 0.0025
dt: 0.001
t_end: 4.0
frame_dt: 0.02
gravity: [0.0, -9.81, 0.0]
domain: {min: [-0.3, -0.2, -0.3], max: [4.80, 1.5, 1.5]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.01}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.6, C_f: 0.015, beta0: 0.25, alpha0: 0.55, eta0: 6.0, eta_max: 10.0,
           relaxation_time: 0.006, cross_l: 0.5, cross_N: 1.0}
boundaries:
  - {shape: box, min: [-0.1, 0.0, 0.0], max: [4.30, 0.3, 1.2], open_top: true}
  - {shape: plate, name: tine, center: [0.1, 0.17, 0.42], size: [0.02, 0.3, 0.02], angle_deg: 0.0,
     motion: {translate: {velocity: [1.0, 0.0, 0.0], start: 0.2, stop: 4.0}}}
  - {shape: plate, name: tine, center: [0.1, 0.17, 0.54], size: [0.02, 0.3, 0.02], angle_deg: 0.0,
     motion: {translate: {velocity: [1.0, 0.0, 0.0], start: 0.2, stop: 4.0}}}
  - {shape: plate, name: tine, center: [0.1, 0.17, 0.66], size: [0.02, 0.3, 0.02], angle_deg: 0.0,
     motion: {translate: {velocity: [1.0, 0.0, 0.0], start: 0.2, stop: 4.0}}}
  - {shape: plate, name: tine, center: [0.1, 0.17, 0.78], size: [0.02, 0.3, 0.02], angle_deg: 0.0,
     motion: {translate: {velocity: [1.0, 0.0, 0.0], start: 0.2, stop: 4.0}}}
fluids:
  - {shape: box, name: "S", min: [0.300, 0.0, 0.780], max: [0.700, 0.08, 0.900], alpha: [0.1, 0.9]}
  - {shape: box, name: "S", min: [0.300, 0.0, 0.600], max: [0.420, 0.08, 0.780], alpha: [0.1, 0.9]}
  - {shape: box, name: "S", min: [0.300, 0.0, 0.540], max: [0.700, 0.08, 0.660], alpha: [0.1, 0.9]}
  - {shape: box, name: "S", min: [0.580, 0.0, 0.420], max: [0.700, 0.08, 0.600], alpha: [0.1, 0.9]}
  - {shape: box, name: "S", min: [0.300, 0.0, 0.300], max: [0.700, 0.08, 0.420], alpha: [0.1, 0.9]}
  - {shape: box, name: "C", min: [0.850, 0.0, 0.780], max: [1.250, 0.08, 0.900], alpha: [0.3, 0.7]}
  - {shape: box, name: "C", min: [0.850, 0.0, 0.420], max: [0.970, 0.08, 0.780], alpha: [0.3, 0.7]}
  - {shape: box, name: "C", min: [0.850, 0.0, 0.300], max: [1.250, 0.08, 0.420], alpha: [0.3, 0.7]}
  - {shape: box, name: "A", min: [1.400, 0.0, 0.300], max: [1.520, 0.08, 0.780], alpha: [0.4, 0.6]}
  - {shape: box, name: "A", min: [1.680, 0.0, 0.300], max: [1.800, 0.08, 0.780], alpha: [0.4, 0.6]}
  - {shape: box, name: "A", min: [1.400, 0.0, 0.780], max: [1.800, 0.08, 0.900], alpha: [0.4, 0.6]}
  - {shape: box, name: "A", min: [1.520, 0.0, 0.540], max: [1.680, 0.08, 0.660], alpha: [0.4, 0.6]}
  - {shape: box, name: "2a", min: [1.950, 0.0, 0.780], max: [2.350, 0.08, 0.900], alpha: [0.5, 0.5]}
  - {shape: box, name: "2a", min: [2.230, 0.0, 0.600], max: [2.350, 0.08, 0.780], alpha: [0.5, 0.5]}
  - {shape: box, name: "2a", min: [1.950, 0.0, 0.540], max: [2.350, 0.08, 0.660], alpha: [0.5, 0.5]}
  - {shape: box, name: "2a", min: [1.950, 0.0, 0.420], max: [2.070, 0.08, 0.600], alpha: [0.5, 0.5]}
  - {shape: box, name: "2a", min: [1.950, 0.0, 0.300], max: [2.350, 0.08, 0.420], alpha: [0.5, 0.5]}
  - {shape: box, name: "0", min: [2.500, 0.0, 0.420], max: [2.620, 0.08, 0.780], alpha: [0.6, 0.4]}
  - {shape: box, name: "0", min: [2.780, 0.0, 0.420], max: [2.900, 0.08, 0.780], alpha: [0.6, 0.4]}
  - {shape: box, name: "0", min: [2.500, 0.0, 0.780], max: [2.900, 0.08, 0.900], alpha: [0.6, 0.4]}
  - {shape: box, name: "0", min: [2.500, 0.0, 0.300], max: [2.900, 0.08, 0.420], alpha: [0.6, 0.4]}
  - {shape: box, name: "2b", min: [3.050, 0.0, 0.780], max: [3.450, 0.08, 0.900], alpha: [0.7, 0.3]}
  - {shape: box, name: "2b", min: [3.330, 0.0, 0.600], max: [3.450, 0.08, 0.780], alpha: [0.7, 0.3]}
  - {shape: box, name: "2b", min: [3.050, 0.0, 0.540], max: [3.450, 0.08, 0.660], alpha: [0.7, 0.3]}
  - {shape: box, name: "2b", min: [3.050, 0.0, 0.420], max: [3.170, 0.08, 0.600], alpha: [0.7, 0.3]}
  - {shape: box, name: "2b", min: [3.050, 0.0, 0.300], max: [3.450, 0.08, 0.420], alpha: [0.7, 0.3]}
  - {shape: box, name: "4", min: [3.600, 0.0, 0.540], max: [3.720, 0.08, 0.900], alpha: [0.9, 0.1]}
  - {shape: box, name: "4", min: [3.720, 0.0, 0.540], max: [3.880, 0.08, 0.660], alpha: [0.9, 0.1]}
  - {shape: box, name: "4", min: [3.880, 0.0, 0.300], max: [4.000, 0.08, 0.900], alpha: [0.9, 0.1]}
