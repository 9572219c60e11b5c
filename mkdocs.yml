site_name: vk — safe flight by learned viability kernels
site_description: Viability-kernel MPC for a fully actuated tilted hexarotor
repo_url: https://github.com/vk-project/vk
edit_uri: ""
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            docstring_style: sphinx
            show_root_heading: true
            members_order: source

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
  - Guides:
      - VBOC datasets: datasets.md
      - The learned kernel: kernel.md
      - The safe MPC: mpc.md
      - Route guidance: guidance.md
      - Evaluation: evaluation.md
      - Safe under model error: robustness.md
      - The platform: platform.md
  - Reference:
      - CLI: cli.md
      - Configuration: config.md
      - File formats: formats.md
      - Python API: api.md
  - Scaling out: scaling.md
  - Results: results/index.md
  - Deviations from the paper: deviations.md
  - Development: development.md
  - Changelog: changelog.md
