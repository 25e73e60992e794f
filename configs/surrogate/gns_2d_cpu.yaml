# CPU-sized GNS: latent 64, 5 layers, 1-layer MLPs, 5 input velocities.
# Measured on the shared 2-core CPU: ~0.2 s per training step (batch 2, ~1000 particles per
# scene, 625 fluid), so 16k steps ~ 55 min; max_time stops it at 65 min whatever the size.
# With more particles per scene lower max_steps (the run stops at max_time anyway).
#   surrogate fit --config configs/surrogate/gns_2d_cpu.yaml --data.root DIR
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 16000
  max_time: "00:01:05:00"
  val_check_interval: 2000
  check_val_every_n_epoch: null
  log_every_n_steps: 50
  gradient_clip_val: 1.0
  enable_progress_bar: false
  default_root_dir: runs/surrogate/gns_2d_cpu
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/surrogate/gns_2d_cpu
      name: logs
model:
  latent_size: 64
  hidden_size: 64
  num_layers: 5
  mlp_layers: 1
  type_embedding_size: 8
  conditioning: concat
  wall_distance: true
  max_num_neighbors: 64
  alpha_loss_weight: 1.0
  lr: 1.0e-3
  lr_final: 1.0e-5
  lr_decay_steps: 16000
  pushforward_probs: [8, 1, 1]
  pushforward_start_step: 5000
data:
  history: 5
  batch_size: 2
  num_workers: 1
  noise_scale: 0.5            # noise_std = 0.5 x rms(acc_std) of the training split (surrogate.data)
  pushforward_steps: 2
  val_rollout_steps: 20
  val_windows_per_traj: 1
checkpoint:
  monitor: val/rollout_mse
  mode: min
  save_last: true
