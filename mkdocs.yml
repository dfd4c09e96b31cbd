# The documentation site: `make docs` builds it into site/ (mkdocs build --strict), from docs/
# and the docstrings of the modules docs/api/ names (mkdocstrings, python handler).
site_name: PMOLOC
site_description: Learning-based control of soft pneumatic actuators (PMOLOC, PILCO, ILMPC)
docs_dir: docs
site_dir: site
strict: true
hooks:
  - scripts/mkdocs_hooks.py   # Sphinx roles in docstrings shown as code
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false   # the signatures carry the types
            show_source: false
            show_root_heading: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - The design:
      - Architecture: architecture.md
      - The method: method.md
      - Baselines: baselines.md
      - Plants: plants.md
      - References: references.md
      - Metrics and verdicts: metrics.md
      - Verdicts: verdicts.md
      - Random streams: random-streams.md
  - Using it:
      - Command line: command-line.md
      - Conventions: conventions.md
      - Reproducing the paper: figures.md
      - Sweeps and clusters: sweeps.md
      - A shared tracking server: tracking-server.md
      - Tuning with Optuna: tuning.md
      - Beyond the paper: beyond-the-paper.md
      - The Gymnasium environment: gymnasium.md
      - Faults: faults.md
      - Rig safety: rig-safety.md
      - Configs, folders, disks, stores: trust.md
      - Benchmarks: benchmarks.md
  - API reference:
      - api/index.md
      - pmoloc.types: api/types.md
      - pmoloc.loop: api/loop.md
      - pmoloc.controllers.pmoloc: api/pmoloc.md
      - pmoloc.plants.sim: api/sim.md
      - pmoloc.references: api/references.md
      - pmoloc.metrics: api/metrics.md
      - pmoloc.errors: api/errors.md
