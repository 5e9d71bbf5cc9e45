site_name: nanosat_jax
site_description: Differentiable JAX models of passively aerodynamically stabilized CubeSats.
docs_dir: docs
strict: true

theme:
  name: material
  font: false  # system fonts: the site loads no web fonts
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy

extra:
  generator: false  # no "Made with" footer link

# API pages api/<module>.md and the notebooks under notebooks/ come from the nav (docs/hooks.py).
hooks:
  - docs/hooks.py
exclude_docs: |
  /hooks.py

nav:
  - Home: index.md
  - Physics: physics.md
  - Notebooks:
      - Monte Carlo: notebooks/monte_carlo.ipynb
      - Sensitivity: notebooks/sensitivity.ipynb
      - Design optimisation: notebooks/design_optimisation.ipynb
  - API:
      - api/index.md
      - constants: api/constants.md
      - orbit: api/orbit.md
      - atmosphere: api/atmosphere.md
      - space_weather: api/space_weather.md
      - geometry: api/geometry.md
      - mesh: api/mesh.md
      - aero: api/aero.md
      - satellite: api/satellite.md
      - ballistic: api/ballistic.md
      - presets: api/presets.md
      - motion: api/motion.md
      - rigid_body: api/rigid_body.md
      - full_model: api/full_model.md
      - validity: api/validity.md
      - integrate: api/integrate.md
      - elliptic: api/elliptic.md
      - closed_form: api/closed_form.md
      - closed_form.roots: api/closed_form.roots.md
      - closed_form.moments: api/closed_form.moments.md
      - closed_form.action: api/closed_form.action.md
      - closed_form.oscillation: api/closed_form.oscillation.md
      - closed_form.functions: api/closed_form.functions.md
      - closed_form.batch: api/closed_form.batch.md
      - descent: api/descent.md
      - sampling: api/sampling.md
      - monte_carlo: api/monte_carlo.md
      - multifidelity: api/multifidelity.md
      - statistics: api/statistics.md
      - figures: api/figures.md
      - rate_noise: api/rate_noise.md
      - probability: api/probability.md
      - design: api/design.md
      - optimise: api/optimise.md
      - demo: api/demo.md
      - config: api/config.md
      - cli: api/cli.md
      - provenance: api/provenance.md

markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - attr_list
  - tables
  # Emphasis only at word boundaries: the docstrings' α*, H*, p* stay asterisks.
  - pymdownx.betterem:
      smart_enable: all
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      ignore_h1_titles: true  # the nav titles, not the notebooks' long headings
      include_source: true
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # Types live in the signatures (jaxtyping), not in the docstrings; some Args entries
            # document several parameters at once ("R, G: ..."), which stay one entry.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_root_heading: false
            show_root_toc_entry: false
            show_source: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true
