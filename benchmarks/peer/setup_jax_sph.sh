#!/usr/bin/env bash
# Build the peer's environments for benchmarks/peer_dambreak.py (both git-ignored):
#   benchmarks/.venv-jax-sph      JAX-SPH 0.1.0 (PyPI, MIT) with its pinned jax/jaxlib 0.4.29: the release as published;
#   benchmarks/.venv-jax-sph-06   the same wheel on jax 0.6.2, the jax its development version's best figure
#                                 (30 ms/step, issue 4) was measured with; its development version is not on PyPI.
# Its metadata says Requires-Python <=3.11, which pip reads as excluding 3.11.x patch releases, so its
# pinned dependencies are installed first and the wheel itself with --no-deps --ignore-requires-python.
# Usage: setup_jax_sph.sh [release|jax06|both]   (default both)
set -euo pipefail
cd "$(dirname "$0")/.."
WHICH=${1:-both}
COMMON=(absl-py "h5py>=3.9" "jraph>=0.0.6.dev0" "matscipy>=0.8" "omegaconf>=2.3" "pandas>=2.1.4" "pyvista>=0.42.2" matplotlib)

build() {  # build VENV JAX-PINS...
    local venv=$1; shift
    python3 -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade pip
    "$venv/bin/python" -m pip install -q "$@" "${COMMON[@]}"
    "$venv/bin/python" -m pip download -q "jax-sph==0.1.0" --no-deps --python-version 3.11 --only-binary=:all: \
        -d "$venv/wheels"
    "$venv/bin/python" -m pip install -q --no-deps --ignore-requires-python "$venv"/wheels/jax_sph-0.1.0-py3-none-any.whl
    "$venv/bin/python" -c "import jax, jax_sph; print('jax', jax.__version__, 'jax_sph', jax_sph.__file__)"
}

if [[ $WHICH == release || $WHICH == both ]]; then
    build .venv-jax-sph "jax[cpu]==0.4.29" "jaxlib==0.4.29" "numpy<2" "scipy<1.14"
fi
if [[ $WHICH == jax06 || $WHICH == both ]]; then
    # jax 0.6 removed jax.tree_map, which the wheel's vendored jax-md imports: peer/run_jax_sph.py aliases it
    build .venv-jax-sph-06 "jax[cpu]==0.6.2" "numpy<2.3" scipy
fi
