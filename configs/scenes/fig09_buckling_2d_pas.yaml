# Fig. 9 of Zhang, Shen et al. (SCA 2024), 2D analogue; physics.md V5 (buckling of a viscous jet).
# The paper pours a jet of honey-like fluid onto the ground. Our scene format has no emitter (fluid is
# only placed at t = 0), so the jet is approximated by a tall thin column (4 cm x 1.3 m) released from
# rest with its foot 0.1 m above the floor: the foot stops on the floor while the rest keeps falling, so
# the column is fed into the contact point like a jet and bends/folds sideways if it is viscous enough
# (Re = rho U d/(c eta_s) ~ 1000 x 1.4 x 0.04/130 ~ 0.4 at the foot). Unlike a real jet it is not
# thinned by gravity on the way down, it speeds up as it falls, and it is finite (~0.5 s of feeding).
# A 2 % jitter of the particle positions (seed 0) breaks the left-right symmetry (5 % at this dt blows up
# right after the foot hits the floor: see docs/physics_decisions.md, solver observations).
# Parameters (paper Sec. 6, buckling paragraph; physics.md §6): C_d0 = 0.85, lambda = 7.5 ms,
# alpha0 = 0.1, beta0 = 0.1, eta0 = 10, eta_max = 13. Not given, chosen here: polymer fraction
# alpha2 = 0.9 (thickening interval: eta_s blends from 29.1 Pa s at rest to kappa*eta0 = 158 Pa s under
# shear, c*eta_s = 26 ... 143 Pa s, honey-like), rho = (900, 1000), eta_f = 0.02 Pa s (Table 1's upper
# end; the solver warns below 1e-3 eta0), C_f = 0, Cross l = 0.5 s, N = 1 (docs/physics_decisions.md),
# the column size and drop.
# Particles: 2080 fluid (s = 5 mm, 8 across), 488 boundary (tank).
# Run time on the shared 2-core machine (--threads 1): about 2 min.
#   torchsph run configs/scenes/fig09_buckling_2d.yaml --out fig09.h5 --threads 1
#   torchsph render fig09.h5 --out fig09.png --color viscosity
name: buckling
dim: 2
method: ours
particle_radius: 0.0025
dt: cfl  # adaptive: at the fixed 0.0004 s the impact compressed beyond the 0.1 volume criterion (docs/physics_decisions.md §4)
t_end: 1.6
frame_dt: 0.02
gravity: [0.0, -9.81]
domain: {min: [-0.1, -0.1], max: [0.7, 1.6]}
jitter: 0.02
solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
phases:
  - {name: water, density: 900.0, viscosity: 0.02}
  - {name: polymer, density: 1000.0, viscosity: 1.0}
material: {C_d0: 0.85, C_f: 0.0, beta0: 0.1, alpha0: 0.1, eta0: 10.0, eta_max: 13.0,
           relaxation_time: 0.0075, cross_l: 0.5, cross_N: 1.0}
boundaries:
  - {shape: box, min: [0.0, 0.0], max: [0.6, 0.3], open_top: true}
fluids:
  - {shape: box, name: jet, min: [0.28, 0.1], max: [0.32, 1.4], alpha: [0.1, 0.9]}
