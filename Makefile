# cisph_par: `make run` (set up, then the default scene on 2 ranks) and `make test`.
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.cisph_installed
NP      ?= 2
SCENE   ?= config/planar_rp_1000.toml
export OMPI_ALLOW_RUN_AS_ROOT=1
export OPENBLAS_NUM_THREADS=1
export OMP_NUM_THREADS=1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
export OMPI_MCA_rmaps_base_oversubscribe=1
export PRTE_MCA_rmaps_default_mapping_policy=:oversubscribe
MPIRUN  := mpirun --oversubscribe -n

.PHONY: setup run test test-serial test-mpi clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

run: $(STAMP)
	$(MPIRUN) $(NP) $(PY) -m cisph_par run $(SCENE) --overwrite

test: test-serial test-mpi

test-serial: $(STAMP)
	$(PY) -m pytest -q tests --ignore=tests/mpi

test-mpi: $(STAMP)
	timeout 900 $(MPIRUN) 2 $(PY) -m pytest -q tests/mpi

clean:
	rm -rf $(VENV) runs
