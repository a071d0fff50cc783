site_name: ibs-force
site_description: Force of an ion beam shepherd's plume on space debris from its central projection
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Guides:
      - From image to force: guide/pipeline.md
      - Calibrating a camera: guide/calibration.md
      - A camera away from the apex: guide/offset-camera.md
      - "Error budgets: sweeps": guide/sweeps.md
      - A tumbling target over time: guide/tracking.md
  - Physics and conventions: physics.md
  - API: api.md
  - Reports:
      - Validation: validation.md
      - "Honesty: scenes nobody designed": honesty.md
      - Performance: performance.md
  - Development: development.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
