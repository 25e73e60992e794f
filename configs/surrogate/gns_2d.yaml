# GNS as in Sanchez-Gonzalez et al. 2020 / LagrangeBench's GNS baseline, for one or more GPUs:
# latent 128, 10 unshared message-passing layers, 2-layer MLPs, 5 input velocities,
# random-walk noise, Adam 1e-4 -> 1e-6, pushforward unrolls, checkpoint on rollout MSE.
#   surrogate fit --config configs/surrogate/gns_2d.yaml --data.root DIR \
#       [--trainer.devices 4 --trainer.strategy ddp]
# noise_std (dataset units per frame) is calibrated from the dataset: noise_scale x rms(acc_std) of the
# training split (surrogate.data.calibrated_noise_std). GNS's 6.7e-4 was tuned for its own data; on ours
# (5 ms frames, acc_std ~3e-4) it widened the acceleration std 2.4x. Set data.noise_std to override.
seed_everything: 0
trainer:
  accelerator: auto
  devices: auto
  strategy: auto
  precision: 32-true
  max_steps: 1000000
  val_check_interval: 10000
  check_val_every_n_epoch: null
  log_every_n_steps: 100
  gradient_clip_val: 1.0
  default_root_dir: runs/surrogate/gns_2d
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/surrogate/gns_2d
      name: logs
model:
  latent_size: 128
  hidden_size: 128
  num_layers: 10
  mlp_layers: 2
  type_embedding_size: 16
  conditioning: concat
  wall_distance: true
  max_num_neighbors: 64
  alpha_loss_weight: 1.0
  lr: 1.0e-4
  lr_final: 1.0e-6
  lr_decay_steps: 1000000
  pushforward_probs: [18, 2, 1, 1]
  pushforward_start_step: 20000
data:
  history: 5
  batch_size: 2
  num_workers: 4
  noise_scale: 0.5
  pushforward_steps: 3
  val_rollout_steps: 20
  val_windows_per_traj: 2
  val_batch_size: 2
checkpoint:
  monitor: val/rollout_mse
  mode: min
  save_last: true
  save_top_k: 2
