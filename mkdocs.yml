site_name: mixip
site_description: Mixtures of Interaction Primitives for multiple agents
repo_name: mixip
docs_dir: docs
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/griffe_paths.py

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Theory: theory.md
  - Mixtures: mixtures.md
  - Multiple agents: agents.md
  - Runtime: runtime.md
  - Simulators: simulators.md
  - Command line: cli.md
  - Writing plugins: plugins.md
  - Examples: examples.md
  - Coming from the thesis: thesis-api.md
  - API reference: api.md

theme:
  name: material
  font: false
  features:
    - content.code.copy
    - navigation.sections
    - toc.follow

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
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            force_inspection: true
            extensions:
              - !relative $config_dir/docs/_hooks/griffe_rst.py
              - !relative $config_dir/docs/_hooks/griffe_plugins.py
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 3
