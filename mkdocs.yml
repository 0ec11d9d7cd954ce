site_name: eant-torch
site_description: EANT neuroevolution (structure and weights, CMA-ES exploitation) in PyTorch
docs_dir: docs
# Build: .venv/bin/mkdocs build --strict --site-dir "$(mktemp -d)"; serve: .venv/bin/mkdocs serve
exclude_docs: |
  *.py
  *.jsonl
  results/**/config.yaml
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight
hooks:
  - docs/gen_config_reference.py   # writes reference/configuration.md from conf/ and the typed configs
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: warn
  not_found: warn
  anchors: warn
nav:
  - Home: index.md
  - Guides:
      - Quick start: guides/quickstart.md
      - Your own problem: guides/own-problem.md
      - Visual servoing: servo.md
      - Pole balancing: pole.md
      - Reproducing the paper: guides/paper.md
      - Running on a Ray cluster: guides/ray.md
      - The genome format: genome.md
      - The NEAT control: neat.md
  - Reference:
      - Configuration: reference/configuration.md
      - API: reference/api.md
  - Design: design.md
  - Reliability: reliability.md
  - Results: results/README.md
  - Measurements: measurements.md
