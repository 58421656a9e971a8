# MERL (its public code's values; docs/baselines.md) on common interest mining. Defaults come from the Python dataclasses (merl_schema);
# this file names the problem and the run, and scales MERL's gradient steps to a CPU (docs/baselines.md).
defaults:
  - merl_schema
  - override hydra/job_logging: stdout
  - _self_

name: merl_cim
max_frames: 3000000  # the paper's budget (Figures 3 and 4)
grad_steps_per_frame: 0.005  # MERL's 1.0 would take about 10 CPU hours per million frames here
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
