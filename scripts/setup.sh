#!/usr/bin/env bash
# Installs what cisph_par needs on a Debian 12/13 machine, once: Debian's MPI stack (parallel
# h5py, petsc4py on /usr/lib/petsc), a venv that sees them, the package in editable mode.
# A second call finds everything present and installs nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
PKGS="python3-petsc4py python3-mpi4py python3-h5py-mpi python3-meshio python3-scipy \
python3-matplotlib python3-numba petsc-dev python3-venv python3-pytest python3-hypothesis openmpi-bin"
missing=""
for p in $PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "setup: installing Debian packages:$missing"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv (system site packages)"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
if ! .venv/bin/python -c "import cisph_par" 2>/dev/null; then
  echo "setup: installing cisph_par (editable, no PyPI dependencies)"
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e . 
fi
# Fail loudly here, not in the middle of a test, if the parallel stack is not the one we expect.
H5PY_ALWAYS_USE_MPI=1 .venv/bin/python - <<'PY'
import h5py, petsc4py, mpi4py, numpy, numba
# Debian picks its parallel h5py build only under mpirun or with H5PY_ALWAYS_USE_MPI set
assert h5py.get_config().mpi, "h5py is not the parallel (mpio) build"
from petsc4py import PETSc
print(f"setup: ok (numpy {numpy.__version__}, numba {numba.__version__}, petsc4py {petsc4py.__version__}, h5py {h5py.__version__} mpi)")
PY
