# The issue-22 study: every run behind docs/surrogate_frontier.md, and the page itself, by one command:
#   OMP_NUM_THREADS=1 python -m surrogate.study configs/surrogate/study.yaml
# Every stage is skipped when its output exists, and a killed run resumes where it stopped (datagen resumes
# by itself, fits with --ckpt_path last); `--only doc` rewrites the page from the stored results alone;
# `--stages data,fit` runs some stages; `--models shipped` some models. Logs: OUT/logs/<stage>-<model>.log.
out: runs/study
doc: docs/surrogate_frontier.md
threads: 1
evaluate:                       # surrogate evaluate options for every model (fresh solver rollouts of its test split)
  speed_scenes: 2
  speed_repeats: 5
  speed_frames: 20
  sinkhorn_stride: 1
models:
  - name: shipped               # the shipped checkpoint: 3 seeds, intervals, bands, counterfactuals, LagrangeBench
    label: "6x64 10 ms (shipped)"
    sweep: configs/surrogate/pretrained_2d_sweep.yaml
    config: configs/surrogate/pretrained_2d.yaml
    seeds: [0, 1, 2]
    ship: surrogate/data/pretrained_2d.ckpt      # seed 0's best checkpoint, stripped (with --ship)
    counterfactual: ["eta0=2:8", "C_d0=0.4:0.8,C_f=0.01:0.04", "C_d0=0.4:0.8"]
    counterfactual_scenes: 8
    lagrangebench: {latent: 64, mp_steps: 6, mlp_layers: 1}   # same step budget as the fit
  - name: l3_h64
    label: "3x64 10 ms"
    sweep: configs/surrogate/pretrained_2d_sweep.yaml
    config: configs/surrogate/pretrained_2d.yaml
    seeds: [0]
    fit_args: ["--model.num_layers", "3"]
  - name: l2_h32
    label: "2x32 10 ms"
    sweep: configs/surrogate/pretrained_2d_sweep.yaml
    config: configs/surrogate/pretrained_2d.yaml
    seeds: [0]
    fit_args: ["--model.num_layers", "2", "--model.latent_size", "32", "--model.hidden_size", "32"]
  - name: large
    label: "6x64 20 ms 8k particles"
    sweep: configs/surrogate/large_2d_sweep.yaml
    config: configs/surrogate/large_2d.yaml
    seeds: [0, 1, 2]
  - name: large_l3_h32
    label: "3x32 20 ms 8k particles"
    sweep: configs/surrogate/large_2d_sweep.yaml
    config: configs/surrogate/large_2d.yaml
    seeds: [0]
    fit_args: ["--model.num_layers", "3", "--model.latent_size", "32", "--model.hidden_size", "32"]
  - name: large_40ms
    label: "3x32 40 ms 8k particles"
    sweep: configs/surrogate/large_2d_sweep.yaml
    sweep_set: ["frame_dt=0.04"]
    config: configs/surrogate/large_2d.yaml
    seeds: [0]
    fit_args: ["--model.num_layers", "3", "--model.latent_size", "32", "--model.hidden_size", "32"]
