site_name: tumbler_ode
site_description: >-
  Reference implementation of the continuum model of granular flow in a half-full bi-axial
  (blinking) spherical tumbler: exact map, diffrax integration with event handling, mixing
  metrics.
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
watch:
  - tumbler_ode
  - validation
  - README.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

# Formulas (pymdownx.arithmatex) are typeset by KaTeX, served from the site itself (no
# network at view time; docs/javascripts/katex/VENDORED.txt says where it comes from).
extra_css:
  - javascripts/katex/katex.min.css
  - stylesheets/extra.css
extra_javascript:
  - javascripts/katex/katex.min.js
  - javascripts/katex-render.js

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [".", "validation"]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

nav:
  - Quick start: index.md
  - The model: MODEL.md
  - Scenes: SCENES.md
  - The study:
      - The paper's study: study.md
      - Running a study: STUDY.md
  - Validation:
      - The suite: validation/README.md
      - The report: validation/report/report.md
  - The paper, claim by claim: PAPER.md
  - API reference:
      - Model: api/model.md
      - Exact solution: api/exact.md
      - Methods and integration: api/integrate.md
      - Shells and mixing: api/mixing.md
      - The study: api/study.md
      - Dynamics, FTLE and volume: api/dynamics.md
      - Orbits, continuation, manifolds: api/orbits.md
      - Effects (diffusion) and the zero-thickness limit: api/effects.md
      - Scenes and validation: api/scenes.md
  - Contributing: CONTRIBUTING.md
  - Changelog: CHANGELOG.md
