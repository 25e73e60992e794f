# Training config of the shipped checkpoint surrogate/data/pretrained_2d.ckpt (make demo evaluates it):
#   datagen generate configs/surrogate/pretrained_2d_sweep.yaml --out data/pretrained_2d
#   surrogate fit --config configs/surrogate/pretrained_2d.yaml --data.root data/pretrained_2d [--seed_everything S]
#   python -m surrogate.checkpoint strip runs/surrogate/pretrained_2d/checkpoints/best-step=N.ckpt \
#       surrogate/data/pretrained_2d.ckpt
#   (the strip step drops the optimiser state: 2.5 MB -> 0.8 MB; python -m surrogate.study runs all of it,
#   three seeds, resumable)
# A CPU-sized GNS (latent 64, 6 unshared layers, 1-hidden-layer MLPs, 5 input velocities), batch 2, with the
# issue-22 model: the gradient-form α update (exactly zero at uniform α), the solver's volume ratio as a node
# input, a graph radius of 4.2 particle radii (the solver's support is 4 r; LagrangeBench's default 3 r is
# 1.5 spacings), pushforward unrolls up to 5 steps, α input noise and mirror augmentation along x (gravity
# is along y and the tank is symmetric). A fit resumes after a kill: the same command with
# --ckpt_path last (checkpoints every val_check_interval steps); progress goes to the CSV log.
# max_time is only a safety stop.
# noise_std is calibrated from the dataset (data.noise_scale x rms acc_std; surrogate.data).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 15000
  max_time: "00:03:00:00"
  val_check_interval: 500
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
  alpha_flux: gradient
  density_feature: true
  graph_radius: 4.2
  alpha_loss_weight: 1.0
  lr: 1.0e-3
  lr_final: 1.0e-5
  lr_decay_steps: 15000
  pushforward_probs: [8, 2, 1, 1, 1, 1]
  pushforward_start_step: 4000
data:
  history: 5
  batch_size: 2
  num_workers: 0
  noise_scale: 0.5
  alpha_noise_scale: 0.5
  mirror_axes: [0]
  pushforward_steps: 5
  val_rollout_steps: 20
  val_windows_per_traj: 2
checkpoint:
  dirpath: runs/surrogate/pretrained_2d/checkpoints     # fixed, so --ckpt_path last finds it after a kill
  monitor: val/rollout_mse
  mode: min
  save_last: true
