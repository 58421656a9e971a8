# CCEA (mainland only) on common interest mining. Defaults come from the Python dataclasses (ccea_schema);
# this file only names the problem and the run.
defaults:
  - ccea_schema
  - override hydra/job_logging: stdout
  - _self_

name: ccea_cim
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
