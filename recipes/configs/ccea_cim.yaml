# CCEA (mainland only) on common interest mining. Defaults come from the Python dataclasses (ccea_schema);
# this file only names the problem and the run.
defaults:
  - ccea_schema
  - _self_

name: ccea_cim
env:
  name: common_interest_mining

hydra:
  run:
    dir: ${out_dir}/${name}/hydra
  output_subdir: null
  job:
    chdir: false
