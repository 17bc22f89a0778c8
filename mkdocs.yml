# The documentation site: `make docs` (mkdocs build --strict into site/), Material theme,
# the API reference from the docstrings (mkdocstrings), the config reference generated from the
# dataclasses (docs/config.md).
site_name: taichi_swarm
site_description: Evolve controllers for robot swarms with limited sensing, in Taichi kernels
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            docstring_style: google
            show_root_heading: true
            heading_level: 2
            members_order: source
validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: info
nav:
  - Home: index.md
  - Tutorials:
      - Your own experiment, and its logs: tutorials/experiment.md
      - On a Dask cluster: tutorials/cluster.md
      - Your own landscape: tutorials/landscape.md
  - Guide:
      - The model: model.md
      - Config reference: config.md
      - Follow-ups from TOML: followups.md
      - Controllers and tasks: controllers.md
      - Optimisers: optimisers.md
      - Environments (Gymnasium, PettingZoo): envs.md
      - The HDF5 logs: runlog.md
      - Reports and the web page: report.md
      - Clusters: cluster.md
      - GPUs: gpu.md
      - Portability: portability.md
      - Reliability: reliability.md
  - API reference: api.md
  - Results:
      - The study reproduced: results/paper/README.md
      - The paper reproduction's report: results/paper/report.md
      - Calibration: results/calibration/README.md
      - Calibration residuals: results/calibration/residuals.md
      - Follow-ups: results/followups/README.md
      - The reality gap: results/reality/README.md
      - Robustness: results/robustness/paper.md
      - Learning through the environment: results/envs/README.md
      - Performance: results/performance/README.md
