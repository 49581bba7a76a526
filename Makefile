# pointfusion developer entry points. `make setup` is idempotent; `make test` is what CI runs (.ci/run).
PYTHON ?= python3
VENV ?= .venv
# torch==2.13.0 resolves from the CPU wheel on this project's machines; override e.g. TORCH_SPEC="torch==2.11.0"
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
BUILD_DEPS := "scikit-build-core>=0.10" "pybind11>=2.12" "cmake>=3.28" ninja
TEST_DEPS := pytest hypothesis scipy expecttest pillow h5py
# the demo's plot and progress bar (optional everywhere else)
DEMO_DEPS := matplotlib tqdm
# `make lint`'s tools (not needed to build or test); clang-format pinned: its output differs between versions
LINT_DEPS := ruff clang-format==23.1.5
CLANG_FORMAT ?= $(VENV)/bin/clang-format
CSRC_FILES = $(shell find csrc -name '*.h' -o -name '*.cpp' -o -name '*.cu' -o -name '*.cuh')
# training time of `make demo` when no small checkpoint is shipped
DEMO_MINUTES ?= 3

.PHONY: setup test bench demo clean lint

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first, then the build tools, then the package built against that torch (no build isolation: the C++ ops
# must be compiled against the torch that runs them).
setup: $(PY)
	$(PIP) install -q "$(TORCH_SPEC)" numpy $(BUILD_DEPS) $(TEST_DEPS)
	$(PIP) install -q --no-build-isolation -e .
	$(PY) -c "import pointfusion; i = pointfusion.info(); print('pointfusion', i['version'], 'backends', i['backends'], 'torch', i['torch'])"

test: setup
	$(PY) -m pytest -q --durations=15 tests

# The README's first command: setup, then the main job (scripts/demo.py): shipped small checkpoint, or a few minutes
# of training on synthetic scenes; depth for the bundled real frame from 200 points; model vs baselines; demo_out/.
demo: setup
	$(PIP) install -q $(DEMO_DEPS)
	$(PY) scripts/demo.py --minutes $(DEMO_MINUTES)

bench: setup
	$(PY) benchmarks/bench_knn.py --device cpu

clean:
	rm -rf build $(VENV) .pytest_cache .hypothesis demo_out runs/demo-small

# Style: ruff (config in pyproject.toml) and clang-format for csrc/ (.clang-format; fix with
# `$(CLANG_FORMAT) -i FILE`). Install both with `$(PIP) install $(LINT_DEPS)`. Not part of `make test` so that CI
# needs no linter.
lint:
	$(PY) -m ruff check .
	$(CLANG_FORMAT) --dry-run --Werror $(CSRC_FILES)
