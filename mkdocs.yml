site_name: wmr-ftc
site_description: Fault-tolerant prescribed-performance trajectory tracking of wheeled mobile robots
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
  font: false        # no Google Fonts: the pages request nothing from another host
exclude_docs: |
  /hooks/
hooks:
  - docs/hooks/scenario_keys.py
  - docs/hooks/math.py
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model and the laws: model.md
  - Baselines from the literature: baselines.md
  - Judged on the performance spec: performance-spec.md
  - Scenario format: scenario-format.md
  - Engines and accuracy: engines.md
  - Campaigns: campaigns.md
  - Campaign tolerance and speed: tolerance.md
  - Stress studies: stress.md
  - "Theorem 1: barrier stalls and saturation": theorem1.md
  - Sampled-data and real-time use: sampled-realtime.md
  - Tuning for a real robot: tuning.md
  - "Learning controllers: the Gymnasium environment": gym.md
  - Reports, figures and exports: reports-exports.md
  - The claims, as measured: claims.md
  - Bad input: bad-input.md
  - API reference: api.md
markdown_extensions:
  - admonition
  - tables
  - toc: {permalink: true}
  - pymdownx.superfences
  - pymdownx.arithmatex: {generic: true}
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            # the docstrings' reST roles, literals and compact entries, converted at build time
            extensions: [docs/hooks/griffe_docstrings.py]
            docstring_section_style: list   # a list, not a table: long types and units are not cut
            show_if_no_docstring: false
            filters: ["!^_"]
            show_source: false
            show_root_heading: true
            members_order: source
            show_signature_annotations: true
extra_css:
  - css/math.css
