# The documentation site: `make docs` builds it into site/ (git-ignored), `make test`
# builds it with --strict, so a broken link, anchor or image, or a page left out of the
# nav, fails the tests.
site_name: locbench
site_description: Camera localizers measured side by side
docs_dir: docs
site_dir: site
strict: true
# Opened from disk (file://), a page must be a file of its own, not a folder's index.
use_directory_urls: false
theme:
  name: material
  # No Google Fonts fetch: the site reads the same offline.
  font: false
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  # Material's offline plugin: search and navigation work from a site opened from disk.
  - offline
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Datasets and formats: datasets.md
  - Scoring results: scoring.md
  - Run folders and their guarantees: run-folders.md
  - Writing a localizer: writing-a-localizer.md
  - Studies: studies.md
  - Clusters: clusters.md
  - Benchmarks: benchmarks.md
  - Reference results: reference-results.md
  - Methods:
      - methods/index.md
      - The paired rule: methods/paired-rule.md
      - The metrics: methods/metrics.md
      - The baselines: methods/baselines.md
