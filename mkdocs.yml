site_name: cabletree
site_description: >-
  Tactile cable following and plug insertion with a tactile-reactive gripper, as behaviour
  trees on a PyBullet simulator and real hardware.
repo_name: cabletree
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
            show_if_no_docstring: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - A task tree in YAML: tutorials/trees.md
      - Your own behaviour and skill: tutorials/behaviours-and-skills.md
      - A model for your own cable: tutorials/your-cable.md
      - Running on hardware: tutorials/hardware.md
      - Bring-up of a new lab: bringup.md
      - Writing a plugin: plugins.md
      - Groot2, editing and watching: groot.md
  - Concepts:
      - Architecture and data flow: architecture.md
      - Frames and set-up: frames.md
      - The backend contract: concepts/backend.md
      - The safety envelope: concepts/safety.md
      - The simulator: concepts/simulator.md
      - Tactile perception: concepts/perception.md
      - The controllers: concepts/control.md
  - Reference:
      - Command line: reference/cli.md
      - Tree files: reference/trees.md
      - Hardware file: reference/hardware-file.md
      - Cable files: reference/cables.md
      - JSON of run and bench: reference/json.md
  - API:
      - Backend contract: api/backends.md
      - Real hardware: api/real.md
      - Simulator: api/sim.md
      - Perception: api/perception.md
      - Control: api/control.md
      - Skills: api/skills.md
      - Trees and runner: api/trees.md
      - Testing and conformance: api/testing.md
      - Plugins and metrics: api/plugins.md
  - Results:
      - The paper's experiments: results.md
      - Insertion, 50 trials: insertion.md
      - The demo tree's settings: demo_tree.md
      - Insertion against clearance: insertion_clearance.md
      - Under injected faults: faults.md
      - Dynamixel bus timing: hardware_bus_timing.md
      - Figures from a run log: figures/README.md
  - Changelog: changelog.md
