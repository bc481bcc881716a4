#!/usr/bin/env bash
# Format, lint and type checks, then the test suite, with the tools that `pip install ".[test]"`
# put into .venv. Extra arguments go to pytest. Each step stops the run on a finding.
set -euo pipefail
cd "$(dirname "$0")"
bin=.venv/bin
"$bin/ruff" format --check .
"$bin/ruff" check .
"$bin/basedpyright" --project pyproject.toml
"$bin/python" -m pytest "$@"
