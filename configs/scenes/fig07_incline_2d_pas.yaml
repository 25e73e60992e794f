# Fig. 7 of Zhang, Shen et al. (SCA 2024), 2D plane-strain analogue; physics.md V1.
# Three equal 0.5 m x 0.5 m blocks, each dropped 0.3 m (smallest gap) onto a 30 deg no-slip plate:
#   newtonian   alpha2 = 0.65 (= alpha0: beta = 0 and r = 0, eta_s = kappa*eta0 = 7.05 Pa s)
#   thinning    alpha2 = 0.30 (< alpha0: beta = beta0*(alpha0-alpha2)/alpha0 = 0.054 1/s, eta_s = 3.07 Pa s)
#   thickening  alpha2 = 0.90 (> alpha0: eq. 31 blends from eta_s(0) = 12.6 to kappa*eta0 = 31.7 Pa s)
# The paper puts the three blocks side by side on one plate; a 2D scene cannot, so this file is a
# batch of three scenes (one block and one plate each) that share dt, switches and geometry.
# Parameters: C_d0 = 1, eta0 = 2, eta_max = 5 (paper Sec. 6, Figs. 7/8 text); alpha0 = 0.65, beta0 = 0.1
# (taken from Fig. 8, physics.md §6); lambda = 6 ms (not given for Fig. 7; physics.md §6);
# eta_f = 0.01 Pa s; rho = 1000 for both phases (C_d0 = 1: no drift, so the densities only scale
# the mass); plate angle 30 deg and drop 0.3 m are physics.md V1's choices (the paper gives neither).
# Cross l, N = 0.5 s, 1 (docs/physics_decisions.md; now also the library defaults, set here explicitly).
# Particles: 3 x 2500 fluid (s = 1 cm), 3 x 2124 plate particles.
# Run time on the shared 2-core machine (--threads 1): about 16 min for t_end = 3.5 s (dt: cfl, 19.7k steps: from
# ~2 s the spray falling freely off the plate end sets the step, down to 0.1 ms; --set t_end=2 halves it).
#   torchsph run configs/scenes/fig07_incline_2d.yaml --out fig07.h5 --threads 1
#   torchsph render fig07.h5 --out fig07.png --color viscosity
# The renderer frames the whole (huge) domain; for pictures framed on the plate run up to 1.3 s with
#   --set t_end=1.3 --set "domain.min=[-3.0,-8.0]" --set "domain.max=[14.0,7.0]"
# (with that domain the thinning scene's spray leaves it, freezing the scene, at t = 1.365 s).
# The plate is 10.6 m long: the impact drives the fluid up to 1.8 m up-slope of the block's rear edge
# (still on the plate), and the Newtonian and thinning fronts run 3-5 m/s down it (in 2D, with no lateral
# spreading, they reach its lower end at ~2 s; the thickening front stays on it). The flat block bottom
# meets the 30 deg plate like a wedge: the impact throws a thin jet (~160 particles at 8-14 m/s; Wagner's
# wedge-impact jet speed pi V/tan(30 deg) is 13 m/s for V = 2.4 m/s) down the plate. No catch tank: that
# spray would pierce a 2-layer wall at dt = 1 ms. Fluid leaving the plate end falls freely, and the domain
# is 120 m x 170 m so that it does not freeze the scene before 3.5 s (leaving the domain is an error).
scenes:
  - &block
    name: newtonian
    dim: 2
    method: ours
    particle_radius: 0.005
    dt: cfl  # adaptive: at the fixed 0.001 s the wedge impact compressed beyond the 0.1 volume criterion (docs/physics_decisions.md §4.1)
    t_end: 3.5
    frame_dt: 0.05
    seed: 0
    gravity: [0.0, -9.81]
    domain: {min: [-40.0, -150.0], max: [80.0, 20.0]}
    solver: {max_volume_error: 5.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
    phases:
      - {name: water, density: 1000.0, viscosity: 0.01}
      - {name: polymer, density: 1000.0, viscosity: 1.0}
    material: {C_d0: 1.0, C_f: 0.0, beta0: 0.1, alpha0: 0.65, eta0: 2.0, eta_max: 5.0,
               relaxation_time: 0.006, cross_l: 0.5, cross_N: 1.0}
    boundaries:
      # centre line y = 4.5 - x tan(30 deg), ends (-2.0, 5.65) and (7.19, 0.35); 2 particle layers, top one 5 mm above
      - {shape: plate, center: [2.5971, 3.0006], size: [10.616, 0.02], angle_deg: -30.0}
    fluids:
      - {shape: box, min: [0.2, 4.69], max: [0.7, 5.19], alpha: [0.35, 0.65], name: block}
  - <<: *block
    name: thinning
    fluids:
      - {shape: box, min: [0.2, 4.69], max: [0.7, 5.19], alpha: [0.7, 0.3], name: block}
  - <<: *block
    name: thickening
    fluids:
      - {shape: box, min: [0.2, 4.69], max: [0.7, 5.19], alpha: [0.1, 0.9], name: block}
