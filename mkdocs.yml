site_name: compassgait
site_description: JAX compass-gait walking on stochastic terrain, and the thesis it reproduces
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.expand
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - tables
  - attr_list
  - md_in_html
  - toc:
      permalink: true
      # GitHub's anchors, so that the same links work on GitHub and on the site
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

hooks:
  - mkdocs_hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # the docstrings name fields in prose, not as typed Google sections
            docstring_options:
              warnings: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

validation:
  nav:
    omitted_files: info   # pages not yet in the nav are still built
  links:
    not_found: warn
    absolute_links: info
    unrecognized_links: info

nav:
  - Home: index.md
  - Findings: findings.md
  - Results: results.md
  - User guide:
      - Model and step: model.md
      - Controllers: controllers.md
      - Terrain: terrain.md
      - Policies as files: policies.md
      - GA, heuristic, tuners: optimize.md
      - MDP, value iteration, MFPT: mdp.md
      - Walking: walking.md
      - Evaluating a policy: evaluation.md
      - The continuous-model pipeline: continuous.md
      - RL environment: env.md
      - Reproduce the thesis: reproduce.md
  - Reference:
      - Architecture: architecture.md
      - Fidelity to the appendix code: fidelity.md
      - Test oracles: test-oracles.md
      - Trust and errors: trust.md
      - Performance: performance.md
      - History: history.md
  - API:
      - compassgait: api/index.md
      - step, batch, closed loop, policies, terrain: api/core.md
      - model: api/model.md
      - control: api/control.md
      - optimize: api/optimize.md
      - mdp: api/mdp.md
      - analysis: api/analysis.md
      - env: api/env.md
      - experiments and reproduce: api/experiments.md
      - infrastructure: api/infrastructure.md
