# The documentation site (its pages in docs/pages/): `mkdocs build -f docs/mkdocs.yml`.
# scripts/test builds it in strict mode, so a broken link or anchor, a page missing from the
# nav or a module the API reference cannot load fails CI; `mkdocs serve -f docs/mkdocs.yml`
# to read it locally.
site_name: quadctl
site_description: MAVLink offboard flight control for a Pixhawk companion computer
docs_dir: pages
site_dir: ../site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [..]
          options:
            docstring_style: null
            show_source: false
            members_order: source
            show_root_heading: true
            show_if_no_docstring: false
            filters: ["!^_"]
nav:
  - Overview: index.md
  - Getting started:
      - The demo: demo.md
      - Install on a companion: install.md
      - ArduPilot set-up: ardupilot.md
      - PX4 set-up and attitude targets: attitude-targets.md
      - Configuration: configuration.md
      - A first flight: first-flight.md
  - Flying:
      - Operating it: operating.md
      - States and failsafes: failsafes.md
      - The flight log and Foxglove: flight-log.md
      - The live view: live.md
  - Analysis:
      - Replay, sweeps and tuning: tuning.md
      - The simulators: simulators.md
      - On the real firmware: firmware.md
  - Engineering:
      - Reliability: reliability.md
      - Performance: performance.md
      - Design notes: design.md
      - Layout: layout.md
  - API reference:
      - Flight core: api/core.md
      - MAVLink: api/mavlink.md
      - Autopilot knowledge: api/autopilot.md
      - Daemon: api/daemon.md
      - Simulators: api/sim.md
      - Tools and shared modules: api/tools.md
