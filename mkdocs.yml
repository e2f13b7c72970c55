# The documentation site: `make docs` builds it into build/site with warnings as errors (--strict).
# mkdocs + mkdocstrings (python handler): the API pages are read from the source by griffe without importing
# jaxdem, so the build compiles nothing and takes seconds; the case-file keys and the CLI pages are generated
# from the SCHEMA and the argument parsers by tools/docs_pages.py (an mkdocs hook), so they cannot drift.
site_name: jaxdem
site_description: Differentiable DEM in JAX for fine, cohesive powders
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: readthedocs
exclude_docs: |
  results_tables.py
  mini_results/
hooks:
  - tools/docs_pages.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            members_order: source
            show_root_heading: true
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 2
markdown_extensions:
  - tables
  - fenced_code
  - toc:
      permalink: true
