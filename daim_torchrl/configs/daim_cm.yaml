# DA-IM on cooperative mining. Defaults come from the Python dataclasses: daim_schema is DAIMConfig(),
# the preset group (daim | daim_fixes | daim_paper | paper; the earlier names laptop_learners, laptop_fixes and
# laptop still work) is DAIMConfig.daim() / .daim_fixes() / .daim_paper() / .paper(). The default, daim, is
# daim_paper with the mainland's and islands' fixes and MERL's structure (the islands' learners trained and migrated
# as one team every generation; docs/deviations.md); preset=daim_paper runs the paper's algorithm as written at
# laptop scale. This file only names the problem and the run.
defaults:
  - daim_schema
  - preset: daim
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
