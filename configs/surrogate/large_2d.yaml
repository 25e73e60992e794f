# Training config of the large-scene family (issue 22 item 6; configs/surrogate/large_2d_sweep.yaml, ~8-9k
# fluid particles per scene, 20 ms frames): the shipped model's architecture and features (6 x 64, gradient-form
# α, volume-ratio input, graph radius 4.2 r, pushforward up to 5, α noise, mirror along x), one window per batch.
#   datagen generate configs/surrogate/large_2d_sweep.yaml --out data/large_2d
#   surrogate fit --config configs/surrogate/large_2d.yaml --data.root data/large_2d [--seed_everything S]
# max_time is the 3-hour budget per seed (wall clock; on a shared machine fewer steps fit in it); the best
# validation checkpoint is used. Resumes after a kill with --ckpt_path last; progress in the CSV log. Leaner
# variants for the speed frontier: --model.num_layers 3 (or 2) --model.latent_size 32 --model.hidden_size 32
# (python -m surrogate.study has them).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 20000
  max_time: "00:03:00:00"
  val_check_interval: 500
  check_val_every_n_epoch: null
  log_every_n_steps: 50
  gradient_clip_val: 1.0
  enable_progress_bar: false
  default_root_dir: runs/surrogate/large_2d
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/surrogate/large_2d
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
  lr_decay_steps: 20000
  pushforward_probs: [8, 2, 1, 1, 1, 1]
  pushforward_start_step: 4000
data:
  history: 5
  batch_size: 1
  num_workers: 0
  noise_scale: 0.5
  alpha_noise_scale: 0.5
  mirror_axes: [0]
  pushforward_steps: 5
  val_rollout_steps: 20
  val_windows_per_traj: 1
checkpoint:
  dirpath: runs/surrogate/large_2d/checkpoints     # fixed, so --ckpt_path last finds it after a kill
  monitor: val/rollout_mse
  mode: min
  save_last: true
