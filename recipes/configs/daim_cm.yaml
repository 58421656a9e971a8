# DA-IM on cooperative mining. Defaults come from the Python dataclasses: daim_schema is DAIMConfig(),
# the preset group (laptop | paper) is DAIMConfig.laptop() / DAIMConfig.paper(); this file only names the
# problem and the run.
defaults:
  - daim_schema
  - preset: laptop
  - _self_

name: daim_cm
algorithm:
  env:
    name: cooperative_mining

hydra:
  run:
    dir: ${run.out_dir}/${name}/hydra
  output_subdir: null
  job:
    chdir: false
