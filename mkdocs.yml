site_name: r2bc
site_description: Round-Robin Behavior Cloning — teach a robot team by demonstrating for one robot at a time
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Home: index.md
  - Work with r2bc:
      - Reproduce the paper: reproduce.md
      - Teach a team in the studio: studio.md
      - Run a user study: study.md
      - Deploy to robots: robots.md
      - Add a VMAS scenario: scenarios.md
  - Results: results.md
  - Reference:
      - Commands (overview): commands.md
      - Command reference: reference/cli.md
      - File formats: reference/formats.md
      - Python API: api.md
      - Architecture: architecture.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
