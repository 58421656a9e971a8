# MRL, Malthusian RL (docs/baselines.md) on common interest mining. Defaults come from the Python dataclasses (mrl_schema);
# this file names the problem and the run.
defaults:
  - mrl_schema
  - override hydra/job_logging: stdout
  - _self_

name: mrl_cim
max_frames: 3000000  # the paper's budget (Figure 4)
env:
  name: common_interest_mining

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
