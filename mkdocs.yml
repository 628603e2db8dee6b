# The documentation site: `make docs` builds it with --strict into out/site (gitignored); CI runs it.
site_name: planner
site_description: Collision-free motion planning for robot arms with a learned, differentiable collision distance
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy
  palette:
    primary: indigo
# scripts and benchmark data live beside the pages (code and tests refer to them there); they are not pages
exclude_docs: |
  *.py
  *.json
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_bases: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 3
            merge_init_into_class: true
            show_if_no_docstring: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Capabilities:
      - Learned distance: learned-distance.md
      - Planning: planning.md
      - Point clouds, depth images, ROS bags: clouds.md
      - Trajectories and timing: trajectories.md
      - Reactive control: reactive-control.md
      - Reactive control on every scenario: reactive.md
      - Pose goals and IK: pose-goals.md
      - New robots: new-robots.md
      - Arms from a URDF alone: arms.md
      - Arms through the planner: robots.md
      - Scale out: scale-out.md
      - Export: export.md
      - Pick and place: pick-and-place.md
      - Pick-and-place rules: manipulation.md
      - Problem generator: generator.md
      - Viewer: VIEWER.md
      - Command line: cli.md
  - Reliability:
      - What success means: reliability.md
      - The cloud certificate: certificate.md
      - Long runs (soak): soak.md
  - Tuning: tuning.md
  - Results:
      - Overview: results/index.md
      - Learned distance: results/learned-distance.md
      - Planning: results/planning.md
      - Speed: results/speed.md
      - Held-out problems: results/generated.md
      - Point clouds: results/clouds.md
      - Trajectories: results/trajectories.md
      - Reactive control: results/reactive.md
      - IK and pose goals: results/pose-goals.md
      - Arms: results/arms.md
      - Pick and place: results/manipulation.md
      - Scale out: results/scale-out.md
      - Profile of solve: profile_trajopt.md
  - Layout: layout.md
  - Walkthroughs: walkthroughs.md
  - API reference: api.md
