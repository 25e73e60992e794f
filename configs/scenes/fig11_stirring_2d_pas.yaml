# Fig. 11 / Table 4 of Zhang, Shen et al. (SCA 2024), 2D analogue; physics.md V3 (high-viscosity-ratio
# stirring). The same geometry as benchmarks/table4_stirring.py (benchmarks/_scenes.py: stir_scene): an
# open-top tank 0.6 m x 0.5 m filled to 0.3 m, a water column (left half) beside a polymer column (right
# half), and a two-blade fan (one 0.26 m x 0.04 m bar through its centre, Akinci volumes) rotating at
# 10 rad/s (tip speed 1.3 m/s) about the centre of the fluid; T = 3 s. The bar's corners pass 1.8 cm above
# the floor: a 0.30 m bar (the first version) swept its corners 1.3 mm through the floor, squeezed the fluid
# between blade and floor and froze the run on max phi at 2.946 s (docs/physics_decisions.md §4.2).
# Parameters (paper Sec. 6, mixing paragraph): water 0.01 Pa s, polymer 10 Pa s (ratio 1000); ours at
# dt = 1 ms. Not given, chosen here (as in table4_stirring.py): ours with alpha0 = 0 (eta_s = eta0 =
# eta_max = 10, beta = 0), lambda = 6 ms, C_d0 = 0.6, C_f = 0.015, rho = 1000 for both phases.
# The paper's left half (IMM at dt = 0.1 ms, phase viscosities (0.01, 10) Pa s, constant C_d = 0.6) is
#   --set method=imm --set dt=0.0001
# Particles: 1608 fluid (s = 1 cm), 448 tank + fan particles.
# Run time on the shared 2-core machine (--threads 1): about 2 min (IMM at 0.1 ms: ten times as many steps).
#   torchsph run configs/scenes/fig11_stirring_2d.yaml --out fig11.h5 --threads 1
#   torchsph render fig11.h5 --out fig11.png --color alpha
name: stirring
dim: 2
method: ours
particle_radius: 0.005
dt: 0.001
t_end: 3.0
frame_dt: 0.02
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [0.7, 2.0]}
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 1000.0, viscosity: 0.01}
  - {name: polymer, density: 1000.0, viscosity: 10.0}
material: {C_d0: 0.6, C_f: 0.015, beta0: 0.0, alpha0: 0.0, eta0: 10.0, eta_max: 10.0, relaxation_time: 0.006}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [0.6, 1.0], open_top: true}  # walls 1 m tall: at the paper reading the fan (tip 10 m/s) flings fluid over 0.5 m walls
  - shape: polygon
    name: fan
    vertices: [[0.17, 0.13], [0.43, 0.13], [0.43, 0.17], [0.17, 0.17]]
    motion: {rotate: {center: [0.3, 0.15], omega: 10.0}}
fluids:   # the fluid is sampled around the bar with a one-spacing notch
  - shape: polygon
    name: water
    vertices: [[0.0, 0.0], [0.3, 0.0], [0.3, 0.12], [0.16, 0.12], [0.16, 0.18], [0.3, 0.18], [0.3, 0.3], [0.0, 0.3]]
    alpha: [1.0, 0.0]
  - shape: polygon
    name: polymer
    vertices: [[0.3, 0.0], [0.6, 0.0], [0.6, 0.3], [0.3, 0.3], [0.3, 0.18], [0.44, 0.18], [0.44, 0.12], [0.3, 0.12]]
    alpha: [0.0, 1.0]
