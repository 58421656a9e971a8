# DA-IM on cooperative mining. Defaults come from the Python dataclasses: daim_schema is DAIMConfig(),
# the preset group (laptop | paper) is DAIMConfig.laptop() / DAIMConfig.paper(); this file only names the
# problem and the run.
defaults:
  - daim_schema
  - preset: laptop
  - _self_

name: daim_cm
max_frames: 3000000  # the paper's budget (Figures 3 and 4 reach ~0.8 within 3M frames)
env:
  name: cooperative_mining

hydra:
  run:
    dir: ${out_dir}/${name}/hydra
  output_subdir: null
  job:
    chdir: false
