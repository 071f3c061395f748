site_name: uavtrack
site_description: Information-driven trajectory optimization of UAV teams tracking a marine target
repo_url: https://github.com/uavtrack/uavtrack
edit_uri: ""
strict: true
docs_dir: docs
site_dir: site
# docs/_hooks/source_tree.py lays the checkout out as the installed package for mkdocstrings.
hooks:
  - docs/_hooks/source_tree.py
exclude_docs: |
  _hooks/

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

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

nav:
  - Home: index.md
  - Using the toolkit:
      - Command line: cli.md
      - Scenarios: scenarios.md
      - Python API: api.md
      - Figures and animations: plots.md
      - Run records and data: records.md
      - Monte Carlo campaigns: campaigns.md
      - Your own controller: controllers.md
      - Your own models: models.md
  - The method:
      - The NMPC: nmpc.md
      - The penalty-gradient solver: gradient.md
      - LVFG baseline: lvfg.md
      - 3-D flight over a curved sea: three_d.md
      - Accuracy by a deadline: deadline.md
      - The paper reproduced: reproduction.md
      - Reliability: reliability.md
      - How the tests check the mathematics: testing.md
      - Architecture: architecture.md
  - API reference:
      - Scenarios: reference/scenarios.md
      - Flying a scenario: reference/closed_loop.md
      - Results and data: reference/results.md
      - Campaigns and reports: reference/campaigns.md
      - Figures and animations: reference/figures.md
      - Extending: reference/extending.md
