site_name: jaxphong
site_description: OpenGL's fixed-function Phong lighting as a differentiable JAX renderer, and material fitting with optimistix
docs_dir: docs
site_dir: site
strict: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light mode}

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
      toc_depth: 3
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

exclude_docs: |
  /hooks/

nav:
  - Home: index.md
  - Installing: install.md
  - User guide:
      - Command line: cli.md
      - Scene files: scene-format.md
      - Lighting model: lighting-model.md
      - Textures and vertex colours: textures.md
      - Differentiation: differentiation.md
      - Fitting: fitting.md
      - Compilation: compilation.md
      - Performance: performance.md
      - Development: development.md
  - Notebooks:
      - Recovering a material: notebooks/01_recover_material.ipynb
      - Speed against accuracy: notebooks/02_speed_vs_accuracy.ipynb
      - Where methods fail: notebooks/03_where_methods_fail.ipynb
      - Recovering a texture: notebooks/04_recover_texture.ipynb
  - API reference:
      - jaxphong: api/jaxphong.md
      - fitting: api/fitting.md

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks/griffe_fields.py:FieldsAsAttributes
              - docs/hooks/griffe_fields.py:CombinedArgsSplit
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            show_signature_annotations: true
            show_attribute_values: false
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: true
            filters: ["!^_"]
            heading_level: 3
