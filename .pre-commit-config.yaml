# pre-commit hooks (README, "Tests"): `make install`, then `.venv/bin/pre-commit install` once.
# Local hooks: ruff and mypy run from the project's venv (.venv, pinned by `make install`), so the
# hooks need no network and check with the very versions `make lint typecheck` uses; eslint runs
# through `make lint-js` (npx fetches the pinned eslint into npm's cache on its first run).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (lint)
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(services|tests|bench)/
      - id: ruff-format
        name: ruff-format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(services|tests|bench)/
      - id: mypy
        name: mypy (services/)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        files: ^services/
        pass_filenames: false  # mypy checks the whole of services/ ([tool.mypy] files)
      - id: eslint
        name: eslint (web/)
        entry: make --no-print-directory lint-js
        language: system
        files: ^web/(src/js/.*\.js|test/.*\.mjs|build\.mjs|eslint\.config\.js)$
        pass_filenames: false
