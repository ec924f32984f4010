site_name: pp_islanded
site_description: Islanded (droop-controlled) AC microgrid power flow for pandapower
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocs-jupyter:
      execute: true
      allow_errors: false
      include_source: true
      kernel_name: python3
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Input tables: input-tables.md
  - Result tables: results.md
  - Theory:
      - The frequency-aware network model: theory/network-model.md
      - Loads: theory/loads.md
      - Droop units, limits, isochronous units: theory/droop.md
      - Virtual impedance: theory/virtual-impedance.md
      - Secondary frequency control: theory/secondary.md
      - Grid-connected islands, ext_grids and gens: theory/grid-connected.md
  - Algorithms: algorithms.md
  - Validation: validation.md
  - Time series: time-series.md
  - Command line: cli.md
  - Examples:
      - Reproducing the study: examples/reproduce_study.ipynb
      - Model features: examples/model_features.ipynb
      - Virtual impedance: examples/virtual_impedance.ipynb
      - Grid-connected and islanded: examples/grid_connected.ipynb
      - Secondary frequency control: examples/secondary_control.ipynb
      - Converting existing nets: examples/convert_existing_nets.ipynb
      - Batch time series: examples/batch_timeseries.ipynb
  - API reference: api.md
  - Development: development.md
