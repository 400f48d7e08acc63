# pre-commit install   (once per clone; the hooks run the project's own .venv, no hook repositories)
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: fast-tests
        name: fast test tier
        entry: bash tools/test.sh --fast
        language: system
        pass_filenames: false
        stages: [pre-push]
