#!/usr/bin/env bash
# The test command (README, .ci/run): set-up from nothing if needed, lint, then the whole test suite
# (library, tabular theory, real-DDS integration across processes, bags, Rerun).
# Usage: bash scripts/test.sh [extra pytest args]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
bash scripts/setup_system.sh
source scripts/env.sh
ruff check .
ruff format --check .  # the one code style (ruff format, line length 120: [tool.ruff] in pyproject.toml)
mypy  # the type check ([tool.mypy] in pyproject.toml: the library and the nodes)
# Two workers (DAC_TEST_WORKERS; 0: one process): the real-DDS tests mostly wait on their nodes (about 0.6 of
# a core each), so two at once roughly halve the suite's time on 2 cores; tests marked xdist_group share a worker.
python -m pytest -q -p no:cacheprovider -n "${DAC_TEST_WORKERS:-2}" --dist loadgroup "$@"
