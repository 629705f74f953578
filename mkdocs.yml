# The documentation site: `python3 -m pip install -e ".[docs]" && mkdocs serve`; CI builds it with
# `mkdocs build --strict` (broken links, missing references and docstring warnings fail).
site_name: conncbf
site_description: Multi-robot connectivity maintenance with Control Barrier Functions (Capelli & Sabattini, ICRA 2020)
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # pages include sections of README.md, benchmarks/README.md and CHANGELOG.md (one source each)
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: false
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Command line:
      - cli.md
      - SLURM: slurm.md
  - Configs: configs.md
  - Data layout: data.md
  - Design decisions: design.md
  - Studies:
      - studies/index.md
      - Global h(x) vs h_local: studies/global_vs_local.md
      - The narrow passage: studies/passage.md
      - The channel: studies/corridor.md
      - Single integrators vs unicycles: studies/unicycle.md
      - Decentralized connectivity: studies/decentralized.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
  - API reference:
      - conncbf: api/conncbf.md
      - core:
          - graph: api/core/graph.md
          - cbf: api/core/cbf.md
          - eigenspace: api/core/eigenspace.md
          - safety filter: api/core/safety_filter.md
          - qp: api/core/qp.md
          - sim: api/core/sim.md
          - dynamics: api/core/dynamics.md
          - tasks: api/core/tasks.md
      - pipeline:
          - catalog: api/pipeline/catalog.md
          - store: api/pipeline/store.md
          - manifest: api/pipeline/manifest.md
      - report: api/report.md
