# The whole set-up is `make demo` or `make test`: each creates .venv when needed,
# installs the project with its dependencies, then runs.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU build of torch: on the project's machines this wheel lies on disk, and
# asking for it first stops an unpinned resolver from pulling a multi-GB CUDA
# build. Override elsewhere, e.g. `make test TORCH_SPEC='torch'`.
TORCH_SPEC ?= torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: install demo test test-fast bench mutation clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)" || $(PY) -m pip install -q torch
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(VENV)/bin/mjrescue demo --out runs/demo

test: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) -m pytest -q -n 2 --timeout 900

test-fast: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) -m pytest -q -m "not slow"

# Mutation testing of the core modules (cosmic-ray; each module scored on a seeded
# sample of its mutants, see mjrescue.train.bench.mutation; SAMPLE=N mutants per module,
# JOBS=N modules side by side). Writes docs/mutation.md. Not part of `make test`.
SAMPLE ?=
JOBS ?= 2
mutation: $(STAMP)
	$(PY) -m pip install -q cosmic-ray
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) -m mjrescue.train.bench.mutation --jobs $(JOBS) $(if $(SAMPLE),--sample $(SAMPLE))

bench: $(STAMP)
	$(PY) -m pip install -q -e ".[bench]"
	$(VENV)/bin/mjrescue bench --out runs/bench

clean:
	rm -rf $(VENV) build *.egg-info
