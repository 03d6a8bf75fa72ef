# The documentation site: `pip install -e ".[docs]"`, then `mkdocs build --strict` (or
# `mkdocs serve`). Figures: `tocc docs-figures`. tests/test_docs.py builds it, runs every code
# block and opens each page in headless Chromium.
site_name: tocc_env
site_description: Time-optimal coverage control of heterogeneous robot teams (Sun et al., Sensors 2022)
repo_name: tocc_env
docs_dir: docs
site_dir: build/site
strict: true
exclude_docs: |
  _hooks/
  __pycache__/
not_in_nav: |
  figures/
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  # No web fonts: the site must load with no network (the browser test checks it).
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment: environment.md
  - Scenarios: scenarios.md
  - Policies: policies.md
  - Agents:
      - Training and evaluation: agents.md
      - "Model card: ppo_shared": agents/ppo_shared.md
      - "Model card: gnn_dagger": agents/gnn_dagger.md
      - "Model card: gnn_relocate": agents/gnn_relocate.md
      - Many machines (RLlib): agents/rllib.md
  - Results:
      - The benchmark: results/benchmark.md
      - Reproducing the paper: reproduction.md
      - Real worlds: results/real-worlds.md
      - Performance: results/performance.md
  - API reference:
      - tocc_env: api/tocc_env.md
      - baselines: api/baselines.md
      - agents: api/agents.md
  - Contributing: contributing.md
  - Changelog: changelog.md

hooks:
  - docs/_hooks/generated.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
      toc_depth: 3
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.details
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            extensions:
              - docs/_hooks/griffe_rst.py:RstToMarkdown
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            heading_level: 3
