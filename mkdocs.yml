site_name: cdl-fmu
site_description: Cooperative deterministic learning control of UGV fleets as FMI components
docs_dir: docs
site_dir: site
strict: true
theme:
  name: readthedocs
# tables wrap their cells to fit the content column (the theme keeps each cell on one line)
extra_css:
  - css/tables.css
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Scenarios and outputs: scenarios.md
  - Reproducing the paper: reproducing.md
  - Where the paper is silent: conventions.md
  - The FMUs: fmus.md
  - Variables: variables.md
  - Other masters: interop.md
  - Python API: api.md
  - Architecture: architecture.md
  - Distributed runs: distributed.md
  - Benchmarks: benchmarks.md
  - Troubleshooting: troubleshooting.md
  - Testing: testing.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
