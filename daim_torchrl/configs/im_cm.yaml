# IM, the Island Model (PPO islands; docs/baselines.md) on cooperative mining. Defaults come from the Python dataclasses (im_schema);
# this file names the problem and the run.
defaults:
  - im_schema
  - override hydra/job_logging: stdout
  - _self_

name: im_cm
max_frames: 5000000  # IM's budget in Figure 3 (DA-IM's: 3 M)
env:
  name: cooperative_mining

# hydra writes nothing of its own: each run's files go to its run directory (<out_dir>/<name>/seed<seed>/).
hydra:
  run:
    dir: .
  sweep:  # --multirun: hydra's multirun.yaml goes to <out_dir>/<name>/
    dir: ${out_dir}/${name}
    subdir: .
  output_subdir: null
  job:
    chdir: false
