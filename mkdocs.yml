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

# docs/hooks.py: the CLI and config references (docs/cli.md, docs/config.md) are generated from the
# argparse parsers and the pydantic models at build time, and the Results nav entry lists every page
# that `vk docs results` wrote under docs/results/.
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  __pycache__/

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            # the docstrings are reStructuredText prose with ``code`` and :class:`roles`, not
            # sections: parsed as sphinx, without a warning for a parameter they do not document
            docstring_style: sphinx
            docstring_options:
              warn_unknown_params: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
            members_order: source
            heading_level: 3

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
  - Guides:
      - VBOC datasets: datasets.md
      - The learned kernel: kernel.md
      - The safe MPC: mpc.md
      - Route guidance: guidance.md
      - Moving obstacles: moving.md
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
