# cavilib on a fresh machine with Python 3.11:
#   make demo        a first look: the tiny twin (params/ci.yaml), all six notebooks, an index
#   make lab         JupyterLab on working copies of notebooks/ (runs/notebooks/)
#   make reproduce   create .venv, install, generate the twin campaign, run the chain for A, B, C
#   make test        install if needed, run pytest and nbval
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo reproduce test pytest nbval lab notebooks bench clean-runs

$(STAMP): pyproject.toml constraints.txt cavilib/simd.py
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) (set PY=/path/to/python3.11)"; exit 1; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip>=24"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[test,dask,bench]"
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (cavilib)" $$($(BIN)/python -m cavilib.simd) >/dev/null
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/cavilib run params/ci.yaml --index
	@echo ""
	@echo "first look done (tiny twin of condition A). Open:"
	@echo "  the index printed above (runs/index.md; \$$CAVILIB_RUNS/index.md if set): every executed"
	@echo "    notebook and figure, each figure with its counterpart in the paper"
	@echo "  runs/ci/figures/*.png             the figures"
	@echo "  make lab                          JupyterLab; the executed notebooks are in runs/ci/,"
	@echo "                                    working copies to re-run in runs/notebooks/"

# B and C run first so that the comparison figures of A (notebooks 02 and 04) include them.
reproduce: $(STAMP)
	$(BIN)/cavilib run params/condition_B.yaml params/condition_C.yaml params/condition_A.yaml --index
	@echo "executed notebooks and figures: runs/<condition>/ ; index: runs/index.md"

# the commit's time as the results' written_utc: two runs give byte-identical summaries
test: export SOURCE_DATE_EPOCH ?= $(shell git log -1 --format=%ct 2>/dev/null || echo 0)
test: $(STAMP)
	$(BIN)/python -m pytest -q tests --ignore=tests/regression
	# the small B and C twins, for the comparison figures of notebooks 02 and 04 (Figs. 10-12)
	$(BIN)/cavilib run params/ci_B.yaml params/ci_C.yaml --only 01-04
	$(BIN)/python -m pytest -q --nbval-lax --nbval-sanitize-with tests/nbval_sanitize.cfg -p no:cacheprovider \
		$(sort $(wildcard notebooks/0*.ipynb))
	# the stored key results against the runs nbval and the chain just made (runs/ci, ci_B, ci_C)
	CAVILIB_REGRESSION_RUNS=runs $(BIN)/python -m pytest -q -p no:cacheprovider tests/regression

pytest: $(STAMP)
	$(BIN)/python -m pytest -q tests --ignore=tests/regression

# JupyterLab (--allow-root when root) on working copies of the notebooks in runs/notebooks/, so
# running them leaves git clean; see tools/lab.py
lab: $(STAMP)
	$(BIN)/python tools/lab.py

notebooks: $(STAMP)
	$(BIN)/python tools/build_notebooks.py

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b; done

clean-runs:
	rm -rf runs/
