# DA-IM on cooperative mining. Defaults come from the Python dataclasses: daim_schema is DAIMConfig(),
# the preset group (laptop | laptop_fixes | laptop_learners | paper) is DAIMConfig.laptop() / .laptop_fixes() / ... The
# default, laptop_learners, is the laptop preset with the mainland's and islands' fixes and MERL's structure (the
# islands' learners trained and migrated as one team every generation; docs/deviations.md);
# preset=laptop runs the paper's algorithm as written. This file only names the problem and the run.
defaults:
  - daim_schema
  - preset: laptop_learners
  - override hydra/job_logging: stdout
  - _self_

name: daim_cm
max_frames: 3000000  # the paper's budget (Figures 3 and 4 reach ~0.8 within 3M frames)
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
