# Everything runs inside .venv (Python 3.11). `make venv` builds it once; other targets depend on it.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test sweep demos pretrain bench tables clean-venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools wheel
	# torch first and by exact version so no CUDA build is ever resolved
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	$(BIN)/rerun analytics disable >/dev/null 2>&1 || true
	touch $(STAMP)

test: venv
	$(BIN)/python -m pytest -q -p no:cacheprovider

sweep: venv
	$(BIN)/python -m ssr.sweep method=ssr_ccd fold=all

demos: venv
	$(BIN)/python -m ssr.demos task=all n=2

bench: venv
	$(BIN)/python -m ssr.bench world

tables: venv
	$(BIN)/python analysis/tables.py

clean-venv:
	rm -rf $(VENV)
