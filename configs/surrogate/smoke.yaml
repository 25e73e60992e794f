# Smoke run: a tiny GNS that trains in a few minutes on 2 CPU cores (the tests use it).
#   surrogate fit --config configs/surrogate/smoke.yaml --data.root DIR
# Dataset facts (dim, phases, parameters, statistics) come from DIR/metadata.json through
# link_arguments; they are not repeated here.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 400
  val_check_interval: 200        # optimisation steps between validations (per epoch if larger)
  check_val_every_n_epoch: null
  log_every_n_steps: 20
  enable_progress_bar: false
  default_root_dir: runs/surrogate/smoke
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/surrogate/smoke
      name: logs
model:
  latent_size: 32
  hidden_size: 32
  num_layers: 2
  mlp_layers: 1
  type_embedding_size: 4
  conditioning: concat
  wall_distance: true
  alpha_loss_weight: 1.0
  lr: 3.0e-3
  lr_final: 1.0e-4
  lr_decay_steps: 400
data:
  history: 3
  batch_size: 2
  num_workers: 0
  noise_scale: 0.5            # noise_std = 0.5 x rms(acc_std) of the training split (surrogate.data)
  pushforward_steps: 0
  val_rollout_steps: 10
  val_windows_per_traj: 1
checkpoint:
  monitor: val/rollout_mse
  mode: min
  save_last: true
