# Default training set of the surrogate: 2D scenes in the spirit of the paper (Zhang, Shen et al.,
# SCA 2024, Figs. 1, 6-9) over many initial α mixtures and material numbers, method `ours`.
#   collapse - two columns of different mixtures collapse towards each other and mix in a tank
#   incline  - a block falls on an inclined plate (angle swept) and slides into the tank
#   stir     - a layered pool is stirred by a rotating paddle (angular velocity swept)
# r = 0.015 (spacing 3 cm, support h = 6 cm), 0.5 s per trajectory stored every 5 ms (101 frames).
# Frames every 5 ms, not 20: at 20 ms particles move ~1/6 of the connectivity radius (4 r then) per frame and
# the per-frame acceleration is 36 % of the velocity scale; the CPU-sized GNS then reached a 20-step
# validation rollout MSE of 5.5e-3 m² after 12k steps, against 1.4e-4 after 2k steps on 5 ms frames.
# Sized for a 2-core CPU (~5 min here); on a GPU raise batch_size, t_end and the split counts.
# Held out (test only, attr held_out = 1): polymer fractions in [0.45, 0.55] for *every* body of a family, so
# no train/valid/in-distribution test scene has any body in that band.
# Run: datagen generate configs/datagen/alpha_sweep_2d.yaml --out data/alpha_sweep_2d
name: alpha_sweep_2d
seed: 2024
batch_size: 6
sampler: sobol
splits: {train: 40, valid: 4, test: 8}          # per family: 120 / 12 / 24 trajectories in all
unstable: {policy: redraw, max_redraws: 3, max_capped_steps: 100}
connectivity_radius: 3.0                        # default_connectivity_radius = 3 r = 1.5 spacings
families:
  - name: collapse
    scene: &base
      dim: 2
      method: ours
      particle_radius: 0.015
      dt: 0.001
      t_end: 0.5
      frame_dt: 0.005
      gravity: [0.0, -9.81]
      domain: {min: [-0.12, -0.12], max: [1.32, 2.4]}
      solver: {max_volume_error: 1.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
      phases:
        - {name: water, density: 1000.0, viscosity: 0.01}
        - {name: polymer, density: 1000.0, viscosity: 1.0}
      boundaries:
        - {shape: box, min: [0.0, 0.0], max: [1.2, 1.4], open_top: true}
      fluids:
        - {shape: box, min: [0.0, 0.0], max: [0.3, 0.6], alpha: [1.0, 0.0]}
        - {shape: box, min: [0.84, 0.0], max: [1.2, 0.45], alpha: [0.0, 1.0]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
      - {body: 1, phase: 1, low: 0.0, high: 1.0}
    params: &materials
      C_d0: {low: 0.3, high: 0.9}
      C_f: {low: 0.005, high: 0.03}
      beta0: {low: 0.1, high: 0.5}
      alpha0: {low: 0.5, high: 0.7}
      eta0: {low: 4.0, high: 8.0, log: true}
      eta_max: {low: 4.0, high: 9.0}  # thickens for every draw: docs/physics_decisions.md §2
      relaxation_time: {low: 0.003, high: 0.02, log: true}
      rho_1: {low: 1000.0, high: 1200.0}
    geometry:
      - {body: 0, size: [{low: 0.24, high: 0.36}, {low: 0.45, high: 0.66}]}
      - {body: 1, size: [{low: 0.24, high: 0.36}, {low: 0.3, high: 0.51}], offset: [{low: -0.12, high: 0.0}, 0.0]}
    held_out:                 # every body: no train/valid body in [0.45, 0.55]; held-out test scenes all there
      num_test: 2
      alpha:
        - {body: 0, low: 0.45, high: 0.55}
        - {body: 1, low: 0.45, high: 0.55}
  - name: incline
    scene:
      <<: *base
      boundaries:
        - {shape: box, min: [0.0, 0.0], max: [1.2, 1.4], open_top: true}
        - {shape: plate, center: [0.45, 0.5], size: [0.7, 0.03], angle_deg: -30.0}
      fluids:
        - {shape: box, min: [0.06, 0.78], max: [0.36, 1.08], alpha: [0.5, 0.5]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
    params:
      <<: *materials
      boundaries.1.angle_deg: {low: -35.0, high: -20.0}
    geometry:
      - {body: 0, size: [{low: 0.24, high: 0.36}, {low: 0.24, high: 0.36}], offset: [{low: 0.0, high: 0.06}, 0.0]}
    held_out:
      num_test: 2
      alpha:
        - {body: 0, low: 0.45, high: 0.55}
  - name: stir
    scene:
      <<: *base
      boundaries:
        - {shape: box, min: [0.0, 0.0], max: [1.2, 1.4], open_top: true}
        - shape: polygon
          vertices: [[0.39, 0.285], [0.81, 0.285], [0.81, 0.315], [0.39, 0.315]]
          motion: {rotate: {center: [0.6, 0.3], omega: 4.0}}
      fluids:   # a pool with a slot for the paddle: left, right, below, above
        - {shape: box, min: [0.0, 0.0], max: [0.3, 0.54], alpha: [1.0, 0.0]}
        - {shape: box, min: [0.9, 0.0], max: [1.2, 0.54], alpha: [1.0, 0.0]}
        - {shape: box, min: [0.3, 0.0], max: [0.9, 0.21], alpha: [0.0, 1.0]}
        - {shape: box, min: [0.3, 0.39], max: [0.9, 0.54], alpha: [1.0, 0.0]}
    alpha:
      - {body: 2, phase: 1, low: 0.0, high: 1.0}
      - {body: 3, phase: 1, low: 0.0, high: 1.0}
      - {body: 0, same_as: 3}
      - {body: 1, same_as: 3}
    params:
      <<: *materials
      boundaries.1.motion.rotate.omega: {low: -8.0, high: 8.0}
    held_out:                 # bodies 2 and 3 (0 and 1 copy 3): the band is removed for every body
      num_test: 2
      alpha:
        - {body: 2, low: 0.45, high: 0.55}
        - {body: 3, low: 0.45, high: 0.55}
