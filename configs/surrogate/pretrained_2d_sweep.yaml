# The sweep the shipped surrogate checkpoint (surrogate/data/pretrained_2d.ckpt) is trained on: small
# 2D scenes of the smoke tank (0.8 m x 0.6 m, r = 0.02 -> ~130 fluid and ~120 wall particles),
# method `ours`, frames every 10 ms (5 steps of 2 ms), 0.6 s per trajectory (61 frames).
#   collapse - two columns of different polymer fractions collapse towards each other and mix
#              (equal phase densities: the solver ignores C_d0 here)
#   drop     - a mixed block falls into a shallow pool of another mixture; the polymer phase is
#              denser (rho_1 in [1000, 1300] kg/m³), so C_d0 matters
# Generate (~2 min on 1 thread) and train (configs/surrogate/pretrained_2d.yaml):
#   datagen generate configs/surrogate/pretrained_2d_sweep.yaml --out data/pretrained_2d
#   surrogate fit --config configs/surrogate/pretrained_2d.yaml --data.root data/pretrained_2d
# The test split is never trained on: `surrogate evaluate --sweep` re-runs it with the solver (fresh
# rollouts), which is what `make demo` reports. Test split per family: 8 in-distribution scenes, then
# held-out bands of 4 scenes each (issue 22 item 2), each cut out of every train/valid/in-distribution
# draw and each varying one thing (the other variables stay in their regular ranges):
#   contrast   - the polymer-fraction contrast |α_0 − α_1| between the two bodies in [0.6, 1]
#                (train and valid: < 0.6), so every band scene mixes strongly
#   eta0_top   - η0 in the top 25 % of its log range [2, 8]: [5.657, 8]
#   tall       - collapse: the left column's height in the top 25 % of [0.36, 0.52] m: [0.48, 0.52]
#   high_drop  - drop: the block's lift in the top 25 % of [0, 0.1] m: [0.075, 0.1]
#   C_d0_top   - drop only (the family with a density contrast): C_d0 in the top 25 % of [0.4, 0.8]
# The domain leaves a splash 1 m of headroom above the tank (a fresh draw with seed 4242 once put a
# particle 2 mm above the old top at y = 0.92).
name: pretrained_2d
seed: 7
batch_size: 8
sampler: sobol
splits: {train: 32, valid: 4, test: 24}             # per family (collapse: 8 + 3 bands x 4 = 20 test)
unstable: {policy: redraw, max_redraws: 3, max_capped_steps: 50}
connectivity_radius: 3.0
families:
  - name: collapse
    splits: {train: 32, valid: 4, test: 20}
    scene: &base
      dim: 2
      method: ours
      particle_radius: 0.02
      dt: 0.002
      t_end: 0.6
      frame_dt: 0.01
      gravity: [0.0, -9.81]
      domain: {min: [-0.24, -0.24], max: [1.04, 1.6]}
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
      - {name: contrast, num_test: 4, contrast: [{bodies: [0, 1], low: 0.6}]}
      - {name: eta0_top, num_test: 4, params: {eta0: {low: 5.657, high: 8.0, log: true}}}
      - {name: tall, num_test: 4, geometry: [{body: 0, size: [null, {low: 0.48, high: 0.52}]}]}
  - name: drop
    scene:
      <<: *base
      fluids:
        - {shape: box, min: [0.3, 0.3], max: [0.5, 0.46], alpha: [0.5, 0.5]}
        - {shape: box, min: [0.0, 0.0], max: [0.8, 0.12], alpha: [1.0, 0.0]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
      - {body: 1, phase: 1, low: 0.0, high: 1.0}
    params:
      <<: *materials
      rho_1: {low: 1000.0, high: 1300.0}
    geometry:
      - {body: 0, size: [{low: 0.16, high: 0.24}, {low: 0.12, high: 0.2}], offset: [{low: -0.2, high: 0.2}, {low: 0.0, high: 0.1}]}
    held_out:
      - {name: contrast, num_test: 4, contrast: [{bodies: [0, 1], low: 0.6}]}
      - {name: eta0_top, num_test: 4, params: {eta0: {low: 5.657, high: 8.0, log: true}}}
      - {name: high_drop, num_test: 4, geometry: [{body: 0, offset: [null, {low: 0.075, high: 0.1}]}]}
      - {name: C_d0_top, num_test: 4, params: {C_d0: {low: 0.7, high: 0.8}}}
