"""Compare methods over seeds and problems at a frame budget: one process per run, then a summary.

    python recipes/compare.py                                       # daim and ccea, cim_c3 and cm_c3, seeds 0-9, 3 M frames
    python recipes/compare.py name=c3 seeds=0-4 problems=cim_c3,cm_c3 jobs=2
    python recipes/compare.py name=c6 problems=cim_c6,cm_c6 frames=3M
    python recipes/compare.py name=n20 methods=daim variant=daim_n20:daim:generations=20
    python recipes/compare.py name=gpu common=device=cuda,logger=wandb   # recipe fields for every run
    python recipes/compare.py dry_run=true                          # what would start or resume
    python recipes/compare.py --help                                # every key, the methods and problems

Writes ``runs/<name>/``: ``runs/<method>/<problem>_c<coupling>/seed<k>/`` (each run's own directory),
``logs/`` (each run process's output), ``summary.csv``, ``fitness_<problem>_c<coupling>.png`` and ``table.md``.
Repeating a command skips the finished runs and resumes the others. A bad input stops before any run with one
line naming it. The options are ``key=value`` as in the other recipes, read by ``daim_torchrl.compare`` (not by
hydra: a comparison is not one recipe's config). See docs/results.md, "Comparing methods".
"""

from daim_torchrl.compare import main

if __name__ == "__main__":
    main()
