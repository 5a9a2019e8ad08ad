site_name: jaxwind
site_description: Monte Carlo stress tests of wind-turbine pitch controllers, in JAX
docs_dir: docs
strict: true
exclude_docs: |
  _gen/
not_in_nav: |
  /tutorials/*.py

theme:
  name: material
  font: false            # no Google Fonts: the site builds and reads offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

hooks:
  - docs/_gen/hooks.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: info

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
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - tutorials/index.md
      - A fault-tolerance study of your own controller: tutorials/fault_tolerance.md
      - Sensitivity maps and Sobol indices: tutorials/sensitivity.md
      - Gradient tuning and its held-out table: tutorials/tuning.md
      - A DLC 1.2 load study from TurbSim files: tutorials/dlc_turbsim.md
      - A ROSCO DISCON.IN on its turbine: tutorials/rosco.md
  - How-to guides:
      - Simulate one turbine: how-to/simulate.md
      - The Python API: how-to/python-api.md
      - Plugins (controller, fault kind, turbine): how-to/plugins.md
      - Study files: how-to/study-files.md
      - Load cases and OpenFAST: how-to/load-cases.md
      - ROSCO: how-to/rosco.md
      - Sensitivity of the design values: how-to/sensitivity.md
      - Tuning the design values: how-to/tuning.md
      - Dask and Slurm: how-to/dask-slurm.md
      - GPU and local devices: how-to/gpu.md
      - The compilation cache: how-to/compilation-cache.md
      - Reading results in pandas: how-to/pandas.md
  - Concepts:
      - The engine: concepts/engine.md
      - The plant and the baseline: concepts/plant-and-baseline.md
      - "The NREL 5-MW model: edge mode, rotational sampling": concepts/nrel5mw-model.md
      - Failure flags and the failure endpoint: concepts/failure-flags.md
      - Common random numbers and the chunk runner: concepts/common-random-numbers.md
      - What the criteria mean: concepts/criteria.md
  - Results:
      - results/index.md
      - The paper's study, reproduced: results/paper-reproduction.md
      - The ablation: results/ablation.md
      - Unknown control direction: results/control-direction.md
      - Model uncertainty: results/model-uncertainty.md
      - The 10,000-turbine study: results/mc-10k.md
      - The tuning benchmark: results/tuning-benchmark.md
      - Loads against OpenFAST: results/openfast-compare.md
      - Speed: results/speed.md
  - Reference:
      - Python API: reference/api.md
      - Command line: reference/cli.md
      - Model specification: MODEL.md
      - Layout of the repository: reference/layout.md
