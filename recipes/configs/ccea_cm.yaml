# CCEA (mainland only) on cooperative mining. Defaults come from the Python dataclasses (ccea_schema);
# this file only names the problem and the run.
defaults:
  - ccea_schema
  - _self_

name: ccea_cm
env:
  name: cooperative_mining

hydra:
  run:
    dir: ${out_dir}/${name}/hydra
  output_subdir: null
  job:
    chdir: false
