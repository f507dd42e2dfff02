# The documentation site: `mkdocs build --strict` (see docs/about-docs.md).
site_name: torchrl_gdq
site_description: Multi-agent Global Dueling Q-learning (GDQ) as a TorchRL extension
docs_dir: docs
site_dir: site
strict: true

# Every warning fails the build (strict): a link to a missing page or anchor, an unresolved
# API cross-reference, a page missing from the nav, a docstring mkdocstrings cannot parse.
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

exclude_docs: |
  _hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle:
        icon: material/weather-night
        name: dark mode
    - scheme: slate
      toggle:
        icon: material/weather-sunny
        name: light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # the docstrings' types live in the signatures, not in the Args lines
              warn_missing_types: false
            extensions:
              - docs/_hooks/rst_roles.py:RstRoles
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_bases: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
            inherited_members: false
            docstring_section_style: table
            scoped_crossrefs: true

# each published report is linked from the generated results/index.md, not listed here
not_in_nav: |
  results/*/report.md

nav:
  - Home: index.md
  - Quick start: quick-start.md
  - Installation: installation.md
  - Concepts:
      - GDQ step by step: concepts/gdq.md
      - Key layout: keys.md
  - Environments:
      - Navigation: envs/navigation.md
      - Cooperative navigation (particle): particle-envs.md
  - Tutorials:
      - tutorials/index.md
      - GDQLoss in your own loop: tutorials/custom-loop.md
      - Porting TorchRL's qmix_vdn.py: tutorials/port-qmix-vdn.md
      - A custom map: tutorials/custom-map.md
      - GDQ vs QMIX: tutorials/compare-qmix.md
      - Cooperative navigation: tutorials/coop-nav.md
  - From simulation to a robot: deployment.md
  - API reference:
      - api/index.md
      - torchrl_gdq: api/package.md
      - modules: api/modules.md
      - objectives: api/objectives.md
      - envs: api/envs.md
      - envs.particle: api/particle.md
      - train: api/train.md
      - cli: api/cli.md
  - Benchmarks:
      - Overview: benchmarks.md
      - Paper reproduction: benchmarks/paper-reproduction.md
      - Cooperative navigation: benchmarks/coop-nav.md
      - Learning speed: benchmarks/learning-speed.md
      - Update cost: benchmarks/update-cost.md
      - Env throughput: benchmarks/env-throughput.md
      - Training throughput: benchmarks/training-throughput.md
      - Contributing results: contributing-results.md
      - Published results: results/index.md
  - Design choices and evidence: design-choices.md
  - Reliability: reliability.md
  - Changelog: changelog.md
  - About these docs: about-docs.md
