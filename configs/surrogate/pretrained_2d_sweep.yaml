# The sweep the shipped surrogate checkpoint (surrogate/data/pretrained_2d.ckpt) is trained on: small
# 2D scenes of the smoke tank (0.8 m x 0.6 m, r = 0.02 -> ~130 fluid and ~120 wall particles),
# method `ours`, frames every 10 ms (5 steps of 2 ms), 0.6 s per trajectory (61 frames).
#   collapse - two columns of different polymer fractions collapse towards each other and mix
#   drop     - a mixed block falls into a shallow pool of another mixture
# Generate (~1 min on 1 thread) and train (~30 min wall-clock, configs/surrogate/pretrained_2d.yaml):
#   datagen generate configs/surrogate/pretrained_2d_sweep.yaml --out data/pretrained_2d
#   surrogate fit --config configs/surrogate/pretrained_2d.yaml --data.root data/pretrained_2d
# The test split is never trained on: `surrogate evaluate --sweep` re-runs it with the solver (fresh
# rollouts), which is what `make demo` reports. Held out for every body: polymer fractions in
# [0.45, 0.55] (train and valid never contain a body there; the held-out test scenes have every body there).
name: pretrained_2d
seed: 7
batch_size: 8
sampler: sobol
splits: {train: 24, valid: 2, test: 4}            # per family
unstable: {policy: redraw, max_redraws: 3, max_capped_steps: 50}
connectivity_radius: 3.0
families:
  - name: collapse
    scene: &base
      dim: 2
      method: ours
      particle_radius: 0.02
      dt: 0.002
      t_end: 0.6
      frame_dt: 0.01
      gravity: [0.0, -9.81]
      domain: {min: [-0.16, -0.16], max: [0.96, 0.92]}
      solver: {max_volume_error: 1.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 50}
      phases:
        - {name: water, density: 1000.0, viscosity: 0.01}
        - {name: polymer, density: 1000.0, viscosity: 1.0}
      boundaries:
        - {shape: box, min: [0.0, 0.0], max: [0.8, 0.6], open_top: true}
      fluids:
        - {shape: box, min: [0.0, 0.0], max: [0.28, 0.48], alpha: [0.5, 0.5]}
        - {shape: box, min: [0.52, 0.0], max: [0.8, 0.32], alpha: [1.0, 0.0]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
      - {body: 1, phase: 1, low: 0.0, high: 1.0}
    params: &materials
      C_d0: {low: 0.4, high: 0.8}
      C_f: {low: 0.01, high: 0.04}
      eta0: {low: 2.0, high: 8.0, log: true}
    geometry:
      - {body: 0, size: [{low: 0.2, high: 0.32}, {low: 0.36, high: 0.52}]}
      - {body: 1, size: [0.28, {low: 0.2, high: 0.36}], offset: [{low: -0.04, high: 0.0}, 0.0]}
    held_out:
      num_test: 2
      alpha:
        - {body: 0, low: 0.45, high: 0.55}
        - {body: 1, low: 0.45, high: 0.55}
  - name: drop
    scene:
      <<: *base
      fluids:
        - {shape: box, min: [0.3, 0.3], max: [0.5, 0.46], alpha: [0.5, 0.5]}
        - {shape: box, min: [0.0, 0.0], max: [0.8, 0.12], alpha: [1.0, 0.0]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
      - {body: 1, phase: 1, low: 0.0, high: 1.0}
    params: *materials
    geometry:
      - {body: 0, size: [{low: 0.16, high: 0.24}, {low: 0.12, high: 0.2}], offset: [{low: -0.2, high: 0.2}, {low: 0.0, high: 0.1}]}
    held_out:
      num_test: 2
      alpha:
        - {body: 0, low: 0.45, high: 0.55}
        - {body: 1, low: 0.45, high: 0.55}
