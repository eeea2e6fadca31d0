# Everything runs inside .venv (Python 3.11). `make venv` builds it once; other targets depend on it.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test test-fast lint sweep comparison replication demos pretrain bench tables clean-venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools wheel
	# torch first and by exact version so no CUDA build is ever resolved
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	$(BIN)/rerun analytics disable >/dev/null 2>&1 || true
	touch $(STAMP)

# Tests run on 2 cores (pytest-xdist; the machines and CI have 2). Every test writes only under its
# own tmp_path, so any split of them across workers is safe (tests/conftest.py). Tests are handed
# out one at a time as a worker frees up (--maxschedchunk=1), slow ones first, so both cores stay
# busy to the end. test-fast: all but @pytest.mark.slow (CLIs in a subprocess, > ~5 s), < 2 min.
TEST_JOBS ?= 2
XDIST = -n $(TEST_JOBS) --dist load --maxschedchunk=1
test: venv
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -p no:cacheprovider $(XDIST)

lint: venv
	$(BIN)/ruff check .

test-fast: venv
	$(BIN)/python -m pytest -q -p no:cacheprovider $(XDIST) -m "not slow"

sweep: venv
	$(BIN)/python -m ssr.sweep method=ssr_ccd fold=all

# The committed comparison (results/cpu): every learned method for policy seeds 0-2, the oracle once
# (it has no learned parts), SSR-CCD in the shifted env (Table 5: 25 trials per task; the
# paper's real robot had 10); finished trials are skipped.
SEEDS ?= 0,1,2
JOBS ?= hydra/launcher=joblib hydra.launcher.n_jobs=2
comparison: venv
	$(BIN)/python -m ssr.sweep method=ssr_ccd,ssr_l2cd,ssr_ccd_ft,spot_q,transporter fold=all policy_seed=$(SEEDS) $(JOBS)
	$(BIN)/python -m ssr.sweep method=oracle fold=all $(JOBS)
	$(BIN)/python -m ssr.sweep method=ssr_ccd fold=all env=shifted trials=25 policy_seed=$(SEEDS) $(JOBS)
	$(BIN)/python analysis/tables.py runs/cpu --out results/cpu
	cp runs/cpu/index.jsonl results/cpu/index.jsonl

# The replication scene set (issue 21): trials 50-99 of every learned method and seed, and the
# oracle, into the same runs/cpu; the tables then show each set and both pooled.
replication: venv
	$(BIN)/python -m ssr.sweep method=ssr_ccd,ssr_l2cd,ssr_ccd_ft,spot_q,transporter fold=all policy_seed=$(SEEDS) first_trial=50 trials=50 $(JOBS)
	$(BIN)/python -m ssr.sweep method=oracle fold=all first_trial=50 trials=50 $(JOBS)
	$(BIN)/python analysis/tables.py runs/cpu --out results/cpu
	cp runs/cpu/index.jsonl results/cpu/index.jsonl

demos: venv
	$(BIN)/python -m ssr.demos task=all n=2

# Every task's SPOT-Q policy for one training seed, two at a time (resumes; finished runs are skipped).
SEED ?= 0
pretrain: venv
	$(BIN)/python -m ssr.pretrain task=all seed=$(SEED) $(JOBS)

bench: venv
	$(BIN)/python -m ssr.bench world

tables: venv
	$(BIN)/python analysis/tables.py

clean-venv:
	rm -rf $(VENV)
