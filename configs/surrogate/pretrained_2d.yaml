# Training config of the shipped checkpoint surrogate/data/pretrained_2d.ckpt (make demo evaluates it):
#   datagen generate configs/surrogate/pretrained_2d_sweep.yaml --out data/pretrained_2d
#   surrogate fit --config configs/surrogate/pretrained_2d.yaml --data.root data/pretrained_2d
#   python -m surrogate.checkpoint strip runs/surrogate/pretrained_2d/logs/version_0/checkpoints/best-step=15000.ckpt \
#       surrogate/data/pretrained_2d.ckpt
#   (the strip step drops the optimiser state: 2.5 MB -> 0.8 MB)
# A CPU-sized GNS (latent 64, 6 unshared layers, 1-hidden-layer MLPs, 5 input velocities), 15000 steps of
# batch 2. The shipped checkpoint is the best validation checkpoint at step 15000 (val/rollout_mse 2.56e-4),
# retrained on data of the current solver (Cross l = 0.5 s, N = 1; the pressure-iteration dt limit):
# datagen 54 s, fit ~27 min wall-clock in one session, 1 thread, on a shared 2-core CPU at load 3-5.
# Its evaluation (surrogate evaluate --sweep, fresh solver rollouts): docs/surrogate_frontier.md.
# max_time is only a safety stop.
# noise_std is calibrated from the dataset (data.noise_scale x rms acc_std; surrogate.data).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 15000
  max_time: "00:00:45:00"
  val_check_interval: 1000
  check_val_every_n_epoch: null
  log_every_n_steps: 50
  gradient_clip_val: 1.0
  enable_progress_bar: false
  default_root_dir: runs/surrogate/pretrained_2d
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/surrogate/pretrained_2d
      name: logs
model:
  latent_size: 64
  hidden_size: 64
  num_layers: 6
  mlp_layers: 1
  type_embedding_size: 8
  conditioning: concat
  wall_distance: true
  wall_feature_radius: 4.0
  max_num_neighbors: 32
  alpha_loss_weight: 1.0
  lr: 1.0e-3
  lr_final: 1.0e-5
  lr_decay_steps: 15000
  pushforward_probs: [8, 1, 1]
  pushforward_start_step: 4000
data:
  history: 5
  batch_size: 2
  num_workers: 0
  noise_scale: 0.5
  pushforward_steps: 2
  val_rollout_steps: 20
  val_windows_per_traj: 2
checkpoint:
  monitor: val/rollout_mse
  mode: min
  save_last: true
