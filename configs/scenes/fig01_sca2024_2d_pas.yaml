# Fig. 1 of Zhang, Shen et al. (SCA 2024), two 2D analogues in one batch; physics.md V6.
# The paper's seven letters "SCA2024" lie flat on the ground and a fork is moved across them. 2D cannot
# hold both the fork and the weight of the letters, so the batch has two scenes:
#   top   seen from above: gravity 0 (it points out of the plane), no floor, no walls; seven glyphs
#         (0.3 m cap height, DejaVu Sans Bold text shapes), each its own mixture, and a fork whose two
#         tines (vertical rods, seen from above as discs of radius 1.2 cm, 10 cm apart) sweep through all
#         seven at 1 m/s from t = 0.2 s. Without floor friction nothing anchors the letters, so the fork
#         pushes them ahead of it instead of cutting through them (the paper's letters are held by the floor).
#   side  seen from the side: the same glyphs, 0.6 m apart, stand on a no-slip floor and slump under
#         gravity, no fork; physics.md V6's footprint (final width) per glyph orders their viscosities.
# Parameters (paper Sec. 6, "SCA2024" paragraph; physics.md §6): C_d0 = 0.6, C_f = 0.015, lambda = 6 ms,
# alpha0 = 0.55, beta0 = 0.25, eta0 = 6, eta_max = 10; polymer fraction alpha2: S 0.9, C 0.7, A 0.6,
# 2 0.5, 0 0.4, 2 0.3, 4 0.1 (S C A: thickening interval, 2 0 2 4: thinning interval).
# Not in the paper: rho = (900, 1000) kg/m^3 (physics.md §6 default, VT-code; with gravity 0 the
# densities only set the inertia and the drift under pressure), eta_f = 0.01 Pa s, Cross l = 0.5 s,
# N = 1 (docs/physics_decisions.md; the library defaults l = 10 s, N = 5 saturate eq. 31).
# Zero-shear / high-shear eta_s (Pa s): S 28.9/95.1, C 20.3/25.4, A 17.1/18.0; 2 0 2 4 have no Cross
# term, eta_s = kappa*eta0 = 13.8, 11.1, 9.2, 6.8, and beta = 0.023, 0.068, 0.114, 0.205 1/s.
# Particles: 4343 (top) + 4297 (side) fluid at s = 8 mm; top: 2 x 9 fork particles (Akinci volumes),
# side: 1357 tank particles.
# Run time on the shared 2-core machine (--threads 1): about 4 min.
#   torchsph run configs/scenes/fig01_sca2024_2d.yaml --out fig01.h5 --threads 1
#   torchsph render fig01.h5 --out fig01.png --color alpha      (or --color viscosity)
scenes:
  - &top
    name: top
    dim: 2
    method: ours
    particle_radius: 0.004
    dt: cfl  # adaptive: at the fixed 0.001 s the impact compressed beyond the 0.1 volume criterion (docs/physics_decisions.md §4)
    t_end: 3.0
    frame_dt: 0.02
    gravity: [0.0, 0.0]
    domain: {min: [-1.0, -1.6], max: [3.8, 1.9]}
    solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
    phases:
      - {name: water, density: 900.0, viscosity: 0.01}
      - {name: polymer, density: 1000.0, viscosity: 1.0}
    material: {C_d0: 0.6, C_f: 0.015, beta0: 0.25, alpha0: 0.55, eta0: 6.0, eta_max: 10.0,
               relaxation_time: 0.006, cross_l: 0.5, cross_N: 1.0}
    boundaries:
      - {shape: sphere, center: [-0.15, 0.1], radius: 0.012, motion: {translate: {velocity: [1.0, 0.0], start: 0.2, stop: 3.2}}}
      - {shape: sphere, center: [-0.15, 0.2], radius: 0.012, motion: {translate: {velocity: [1.0, 0.0], start: 0.2, stop: 3.2}}}
    fluids:
    - {shape: text, name: S, text: "S", origin: [0.10, 0.0], height: 0.3, alpha: [0.1, 0.9]}
    - {shape: text, name: C, text: "C", origin: [0.46, 0.0], height: 0.3, alpha: [0.3, 0.7]}
    - {shape: text, name: A, text: "A", origin: [0.82, 0.0], height: 0.3, alpha: [0.4, 0.6]}
    - {shape: text, name: "2a", text: "2", origin: [1.18, 0.0], height: 0.3, alpha: [0.5, 0.5]}
    - {shape: text, name: "0", text: "0", origin: [1.54, 0.0], height: 0.3, alpha: [0.6, 0.4]}
    - {shape: text, name: "2b", text: "2", origin: [1.90, 0.0], height: 0.3, alpha: [0.7, 0.3]}
    - {shape: text, name: "4", text: "4", origin: [2.26, 0.0], height: 0.3, alpha: [0.9, 0.1]}
  - <<: *top
    name: side
    gravity: [0.0, -9.81]
    domain: {min: [-0.2, -0.2], max: [4.7, 1.0]}
    boundaries:
      - {shape: box, min: [0.0, 0.0], max: [4.5, 0.6], open_top: true}
    fluids:
      - {shape: text, name: S, text: "S", origin: [0.15, 0.0], height: 0.3, alpha: [0.1, 0.9]}
      - {shape: text, name: C, text: "C", origin: [0.75, 0.0], height: 0.3, alpha: [0.3, 0.7]}
      - {shape: text, name: A, text: "A", origin: [1.35, 0.0], height: 0.3, alpha: [0.4, 0.6]}
      - {shape: text, name: "2a", text: "2", origin: [1.95, 0.0], height: 0.3, alpha: [0.5, 0.5]}
      - {shape: text, name: "0", text: "0", origin: [2.55, 0.0], height: 0.3, alpha: [0.6, 0.4]}
      - {shape: text, name: "2b", text: "2", origin: [3.15, 0.0], height: 0.3, alpha: [0.7, 0.3]}
      - {shape: text, name: "4", text: "4", origin: [3.75, 0.0], height: 0.3, alpha: [0.9, 0.1]}
