# A family where a surrogate can pay (issue 22 item 6): two columns of different polymer fractions collapse
# towards each other in a 1.6 m x 1.0 m tank, 2D, method `ours`, r = 0.004 (spacing 8 mm) -> about 9.4k fluid
# and 0.9k wall particles per scene. Frames every 20 ms (a stride of 40 solver steps of 0.5 ms), 1 s per
# trajectory (51 frames): the solver's cost per stored frame grows with the stride, the surrogate's does not,
# which is where a speedup comes from at this size (a 6x64 GNS frame at 10k particles costs about one 10 ms
# solver frame on the 2-core CPU).
#   datagen generate configs/surrogate/large_2d_sweep.yaml --out data/large_2d          (~15 min on 1 thread)
#   surrogate fit --config configs/surrogate/large_2d.yaml --data.root data/large_2d     (<= 3 CPU-hours a seed)
# Held out (test only): the polymer-fraction contrast between the columns in [0.6, 1] (train: < 0.6).
# Smaller for a quick check of the pipeline: --scene-set particle_radius=0.01 (about 1.5k fluid particles).
name: large_2d
seed: 11
batch_size: 2
sampler: sobol
splits: {train: 16, valid: 2, test: 12}
unstable: {policy: redraw, max_redraws: 3, max_capped_steps: 100}
connectivity_radius: 3.0
families:
  - name: collapse
    scene:
      dim: 2
      method: ours
      particle_radius: 0.004
      dt: 0.0005
      t_end: 1.0
      frame_dt: 0.02
      gravity: [0.0, -9.81]
      domain: {min: [-0.1, -0.1], max: [1.7, 2.2]}
      solver: {max_volume_error: 1.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
      phases:
        - {name: water, density: 1000.0, viscosity: 0.01}
        - {name: polymer, density: 1000.0, viscosity: 1.0}
      boundaries:
        - {shape: box, min: [0.0, 0.0], max: [1.6, 1.0], open_top: true}
      fluids:
        - {shape: box, min: [0.0, 0.0], max: [0.5, 0.7], alpha: [0.5, 0.5]}
        - {shape: box, min: [1.1, 0.0], max: [1.6, 0.5], alpha: [1.0, 0.0]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
      - {body: 1, phase: 1, low: 0.0, high: 1.0}
    params:
      C_d0: {low: 0.4, high: 0.8}
      C_f: {low: 0.01, high: 0.04}
      eta0: {low: 2.0, high: 8.0, log: true}
    geometry:
      - {body: 0, size: [{low: 0.4, high: 0.56}, {low: 0.6, high: 0.76}]}
      - {body: 1, size: [0.5, {low: 0.4, high: 0.56}], offset: [{low: -0.06, high: 0.0}, 0.0]}
    held_out:
      - {name: contrast, num_test: 4, contrast: [{bodies: [0, 1], low: 0.6}]}
