#!/usr/bin/env bash
# SBX (Stable-Baselines3 in JAX, `sbx-rl`) for benchmarks/speed/bench_throughput.py only, pinned, in a venv of
# its own (build/sbx-venv) so that JAX never enters the project venv. The project venv's site-packages
# are appended to its path (a .pth file), so torch, numpy, gymnasium and MuJoCo are the same builds in
# both; pip installs only what is missing there (JAX, flax, optax, SB3). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${SBX_VENV:-build/sbx-venv}
SBX="sbx-rl==0.28.0"
SB3="stable-baselines3==2.9.2"
if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c "import sbx" 2>/dev/null; then
  exit 0
fi
python3 -m venv "$VENV"
project_site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
own_site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$project_site" > "$own_site/project_venv.pth"
"$VENV/bin/python" -m pip install -q "$SBX" "$SB3"
"$VENV/bin/python" -c "import sbx, jax; print('sbx', sbx.__version__, 'jax', jax.__version__)"
