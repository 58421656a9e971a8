# The documentation site: docs/*.md and an API reference generated from the docstrings.
# pip install -e ".[docs]"; mkdocs serve (local preview) or mkdocs build --strict (what .ci/run checks).
site_name: daim-torchrl
site_description: DA-IM (Diversity Aligned Island Model, Dixit & Tumer, GECCO 2024) and asymmetric mining environments, TorchRL-native.
docs_dir: docs
strict: true
# The saved comparisons' tables (docs/data/<batch>/*.md) are data, built as pages but not in the navigation.
not_in_nav: |
  /data/

theme:
  name: material
  features:
    - content.code.copy
    - navigation.top
    - navigation.sections
    - search.highlight

# Every link, anchor and page is checked: a broken one is a warning, and a warning fails --strict.
validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
      # GitHub's heading ids, so that the same anchors work on the site and in the repository's Markdown.
      slugify: !!python/object/apply:pymdownx.slugs.slugify
        kwds:
          case: lower
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # Google-style sections; tools/griffe_markup.py turns the reST roles (:class:`~x.Y`) into code spans
            # and documents every object once, at the module that defines it.
            docstring_style: google
            extensions:
              - tools/griffe_markup.py:RestMarkup
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 1
            show_submodules: true
            members_order: source
            merge_init_into_class: true
            docstring_options:
              ignore_init_summary: true
              # The docstrings' Returns are prose (one item), the types are the annotations, several
              # parameters may share one line ("classes_x, ids_x: ..."): none of these is a mistake here.
              returns_multiple_items: false
              warn_missing_types: false
              warn_unknown_params: false
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true

nav:
  - Home: index.md
  - The algorithm:
      - Algorithm map: algorithm.md
      - Mainland, policies, rollouts: mainland.md
      - Islands: islands.md
      - ES: es.md
      - Alignment: alignment.md
      - Metrics: metrics.md
      - Metrics reference: metrics_reference.md
      - Deviations: deviations.md
  - Using it:
      - Environments: environments.md
      - Components as drop-in parts: components.md
      - Examples: examples.md
      - Every setting: config.md
      - Runs: runs.md
      - Logging: logging.md
      - Distributed runs: distributed.md
  - Baselines and results:
      - Baselines: baselines.md
      - Results: results.md
      - Performance: performance.md
      - Notebook: notebook.md
  - Architecture: architecture.md
  - API reference:
      - algorithms: api/algorithms.md
      - alignment: api/alignment.md
      - archives: api/archives.md
      - behavior: api/behavior.md
      - buffers: api/buffers.md
      - compare: api/compare.md
      - config: api/config.md
      - cores: api/cores.md
      - diagnostics: api/diagnostics.md
      - envs: api/envs.md
      - es: api/es.md
      - evaluation: api/evaluation.md
      - explorer: api/explorer.md
      - island: api/island.md
      - keys: api/keys.md
      - launch: api/launch.md
      - learner_reward: api/learner_reward.md
      - learners: api/learners.md
      - lineage: api/lineage.md
      - logging: api/logging.md
      - mainland: api/mainland.md
      - metric_names: api/metric_names.md
      - metrics: api/metrics.md
      - operators: api/operators.md
      - plots: api/plots.md
      - policies: api/policies.md
      - ray_actors: api/ray_actors.md
      - ray_cluster: api/ray_cluster.md
      - recipe: api/recipe.md
      - rollout: api/rollout.md
      - rundir: api/rundir.md
      - seeding: api/seeding.md
      - stopping: api/stopping.md
      - teams: api/teams.md
      - validation: api/validation.md
      - wandb_offline: api/wandb_offline.md
