# Fig. 7 of Zhang, Shen et al. (SCA 2024), 3D at the paper's size; physics.md V1. For a GPU.
# Three equal 0.5 m cubes side by side (0.3 m apart in z) on one 30 deg no-slip plate (8 m x 2.6 m), each
# dropped 0.3 m (smallest gap): left Newtonian alpha2 = 0.65 (= alpha0), middle thinning alpha2 = 0.30,
# right thickening alpha2 = 0.90 - the paper's arrangement; T = 3.5 s.
# Parameters as in fig07_incline_2d.yaml: C_d0 = 1, eta0 = 2, eta_max = 5 (paper); alpha0 = 0.65,
# beta0 = 0.1 (from Fig. 8); lambda = 6 ms, eta_f = 0.01 Pa s, rho = 1000 for both phases, angle and drop
# (physics.md V1); Cross l = 0.5 s, N = 1 (docs/physics_decisions.md).
# Particles: 3 x 15000 fluid = 45000 (s = 2 cm, 25 x 24 x 25 per block; the paper: 52k), 104000 plate
# particles (2 layers). Building the batch takes ~1 min on one CPU core (fluid-wall overlap check).
# Built and stepped here only as a smoke test (--set t_end=0.004); expected GPU cost ~3500 steps of
# ~47k fluid particles. Front positions: benchmarks/fig07_ablation.py reads the 2D file, not this one.
#   torchsph run configs/scenes/fig07_incline_3d.yaml --out fig07_3d.h5 --device cuda
#   torchsph render fig07_3d.h5 --out fig07_3d.png --color viscosity
name: incline3d
dim: 3
method: ours
particle_radius: 0.01
dt: 0.001
t_end: 3.5
frame_dt: 0.05
gravity: [0.0, -9.81, 0.0]
domain: {min: [-40.0, -100.0, -40.0], max: [40.0, 20.0, 40.0]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 1.0, C_f: 0.0, beta0: 0.1, alpha0: 0.65, eta0: 2.0, eta_max: 5.0,
           relaxation_time: 0.006, cross_l: 0.5, cross_N: 1.0}
boundaries:
  # centre line y = 4.5 - x tan(30 deg) in every z, from x = -2.0 (y = 5.65) to x = 4.93 (y = 1.65)
  - {shape: plate, center: [1.4641, 3.6547, 1.05], size: [8.0, 0.04, 2.6], angle_deg: -30.0, axis: [0.0, 0.0, 1.0]}
fluids:
  - {shape: box, name: newtonian, min: [0.2, 4.69, 0.0], max: [0.7, 5.19, 0.5], alpha: [0.35, 0.65]}
  - {shape: box, name: thinning, min: [0.2, 4.69, 0.8], max: [0.7, 5.19, 1.3], alpha: [0.7, 0.3]}
  - {shape: box, name: thickening, min: [0.2, 4.69, 1.6], max: [0.7, 5.19, 2.1], alpha: [0.1, 0.9]}
