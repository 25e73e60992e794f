# The sweep the CURRENTLY shipped checkpoint (surrogate/data/pretrained_2d.ckpt, issue 13, trained before
# issue 22 with the pair-flux α head) was trained on, kept until that checkpoint is retrained on
# configs/surrogate/pretrained_2d_sweep.yaml (issue 22: held-out bands, a density-contrast family). `make demo`
# and the shipped-checkpoint tests evaluate it here. Changed since its training: only the domain, which now
# leaves a splash headroom (a fresh draw with seed 4242 put a particle 2 mm above the old top y = 0.92);
# the scenes are otherwise the same.
# Small 2D scenes of the smoke tank (0.8 m x 0.6 m, r = 0.02 -> ~130 fluid and ~120 wall particles),
# method `ours`, frames every 10 ms (5 steps of 2 ms), 0.6 s per trajectory (61 frames).
#   collapse - two columns of different polymer fractions collapse towards each other and mix
#   drop     - a mixed block falls into a shallow pool of another mixture
# Held out for every body: polymer fractions in [0.45, 0.55].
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
