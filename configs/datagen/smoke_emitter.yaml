# Smoke sweep with an inflow emitter: a polymer-rich jet poured into a small open tank holding a water
# block, for the LagrangeBench round trip on emitter scenes (benchmarks/validation/lagrangebench_roundtrip.sh
# configs/datagen/smoke_emitter.yaml) and the tests. The block's polymer fraction comes from a grid, the
# material from Sobol draws. r = 0.02 → 28 block and 36 jet particles (9 layers of 4), ~120 wall particles.
# In the dataset the jet's rows are fluid from the frame they are emitted in and parked outside the
# container before (datagen/lagrangebench.py, emitters).
name: smoke_emitter
seed: 0
batch_size: 4
sampler: sobol
splits: {train: 4, valid: 1, test: 2}
unstable: {policy: redraw, max_redraws: 2, max_capped_steps: 50}
connectivity_radius: 3.0
scene:
  dim: 2
  method: ours
  particle_radius: 0.02
  dt: 0.002
  t_end: 0.5
  frame_dt: 0.02
  gravity: [0.0, -9.81]
  domain: {min: [-0.16, -0.16], max: [0.96, 0.92]}
  solver: {max_volume_error: 1.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 50}
  phases:
    - {name: water, density: 1000.0, viscosity: 0.01}
    - {name: polymer, density: 1000.0, viscosity: 1.0}
  viscosity: 0.05
  boundaries:
    - {shape: box, min: [0.0, 0.0], max: [0.8, 0.6], open_top: true}
    - {shape: emitter, position: [0.3, 0.72], direction: [0.0, -1.0], width: 0.16, velocity: 0.8,
       alpha: [0.3, 0.7], stop: 0.4}
  fluids:
    - {shape: box, min: [0.52, 0.0], max: [0.8, 0.16], alpha: [1.0, 0.0]}
alpha:
  - {body: 0, phase: 1, values: [0.0, 0.3]}
params:
  C_d0: {low: 0.4, high: 0.8}
  eta0: {low: 2.0, high: 8.0, log: true}
