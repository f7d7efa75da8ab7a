# Hooks run at `git commit`: ruff (lint, with fixes), ruff format, and mypy as `make lint` runs
# it. Every hook is local and runs the virtualenv's own tools (`make setup`), at the locked
# versions and without network. Once per clone:
#   pip install pre-commit   (or pipx install pre-commit)
#   pre-commit install
# `pre-commit run --all-files` runs them on the whole tree; `make format` is the same fixes alone.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --fix --exit-non-zero-on-fix
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types_or: [python, pyi]
      # mypy checks whole packages (a change in one module can break its importers), so it
      # runs once per commit, not on the staged files alone
      - id: mypy
        name: mypy (multical, app)
        entry: sh -c '.venv/bin/mypy && .venv/bin/mypy -p app'
        language: system
        files: ^(multical|app)/.*\.pyi?$
        pass_filenames: false
      - id: mypy-bench
        name: mypy (bench)
        entry: .venv/bin/mypy --config-file bench/mypy.ini bench
        language: system
        files: ^(multical|app|bench)/.*\.pyi?$
        pass_filenames: false
      - id: mypy-tests
        name: mypy (tests)
        entry: .venv/bin/mypy --config-file tests/mypy.ini tests
        language: system
        files: ^(multical|app|tests)/.*\.pyi?$
        pass_filenames: false
