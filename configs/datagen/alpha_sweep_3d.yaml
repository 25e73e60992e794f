# 3D GPU-sized variant of alpha_sweep_2d: two columns of different mixtures collapse and mix in a
# tank, and a block slides down an inclined plate into it (method `ours`, r = 0.01, 3-10k fluid and
# 11-13k wall particles per scene, 1.0 s stored every 0.02 s). Stirring has no 3D counterpart yet (polygon
# boundaries are 2D only). Run on G GPUs:
#   torchrun --nproc_per_node=G -m datagen generate configs/datagen/alpha_sweep_3d.yaml --out data/alpha_sweep_3d --device cuda
name: alpha_sweep_3d
seed: 2025
batch_size: 8
sampler: sobol
splits: {train: 64, valid: 8, test: 16}         # per family
unstable: {policy: redraw, max_redraws: 3, max_capped_steps: 100}
connectivity_radius: 3.0                        # default_connectivity_radius = 3 r = 1.5 spacings
families:
  - name: collapse
    scene: &base
      dim: 3
      method: ours
      particle_radius: 0.01
      dt: 0.001
      t_end: 1.0
      frame_dt: 0.02
      gravity: [0.0, -9.81, 0.0]
      domain: {min: [-0.08, -0.08, -0.08], max: [1.08, 1.08, 0.48]}
      solver: {max_volume_error: 1.0e-4, max_divergence_error: 1.0e-3, min_iterations: 2, max_iterations: 100}
      phases:
        - {name: water, density: 1000.0, viscosity: 0.01}
        - {name: polymer, density: 1000.0, viscosity: 1.0}
      boundaries:
        - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.6, 0.4], open_top: true}
      fluids:
        - {shape: box, min: [0.0, 0.0, 0.0], max: [0.24, 0.4, 0.4], alpha: [1.0, 0.0]}
        - {shape: box, min: [0.7, 0.0, 0.0], max: [1.0, 0.3, 0.4], alpha: [0.0, 1.0]}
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
      - {body: 0, size: [{low: 0.18, high: 0.3}, {low: 0.3, high: 0.44}, 0.4]}
      - {body: 1, size: [{low: 0.2, high: 0.3}, {low: 0.2, high: 0.34}, 0.4], offset: [{low: -0.1, high: 0.0}, 0.0, 0.0]}
    held_out:
      num_test: 4
      alpha:
        - {body: 0, low: 0.45, high: 0.55}
  - name: incline
    scene:
      <<: *base
      boundaries:
        - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.6, 0.4], open_top: true}
        - {shape: plate, center: [0.38, 0.38, 0.2], size: [0.56, 0.02, 0.4], angle_deg: -30.0, axis: [0.0, 0.0, 1.0]}
      fluids:
        - {shape: box, min: [0.04, 0.62, 0.05], max: [0.34, 0.92, 0.35], alpha: [0.5, 0.5]}
    alpha:
      - {body: 0, phase: 1, low: 0.0, high: 1.0}
    params:
      <<: *materials
      boundaries.1.angle_deg: {low: -35.0, high: -20.0}
    geometry:
      - {body: 0, offset: [{low: 0.0, high: 0.04}, 0.0, 0.0]}
    held_out:
      num_test: 4
      alpha:
        - {body: 0, low: 0.45, high: 0.55}
