# Two commands for users (README): `make demo` and `make test`. Both install everything they
# need (Debian packages, .venv, the CPU build of torch, the package) and are idempotent.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMPS := .stamps
APT_PACKAGES := build-essential cmake pkg-config libeigen3-dev libflann-dev liblz4-dev libpcl-dev \
	libgtest-dev
# Rebuild the package whenever a tracked source changes.
SOURCES := $(shell git ls-files cpp bindings python CMakeLists.txt pyproject.toml 2>/dev/null)
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup demo test cpp-test install-check stubs lint format clean

setup: $(STAMPS)/installed

# Installs whatever of APT_PACKAGES is missing (a no-op when all are there).
APT_ENSURE = missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "apt-get install$$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

$(STAMPS)/apt:
	@$(APT_ENSURE)
	@mkdir -p $(STAMPS) && touch $@

$(STAMPS)/venv: $(STAMPS)/apt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	# The CPU build on disk, first: anything that asks for plain `torch` later is then satisfied.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q "scikit-build-core>=0.10,<2" "pybind11>=2.12,<4" build
	@touch $@

$(STAMPS)/installed: $(STAMPS)/venv $(SOURCES)
	$(BIN)/pip install -q --no-build-isolation ".[all,test,bench,dev]"
	@touch $@

demo: setup
	$(BIN)/surfelcore demo

test: setup cpp-test
	$(BIN)/python -m pytest -q
	$(MAKE) install-check

# The type stubs of the compiled modules, regenerated from the built binding (tests compare them).
stubs: setup
	$(BIN)/python -m pybind11_stubgen surfelcore._core surfelcore._pcl -o build/stubs
	cp build/stubs/surfelcore/_core.pyi build/stubs/surfelcore/_pcl.pyi python/surfelcore/

# The C++ core's GoogleTest suite (no Python): serial vs OpenMP results, the refinement. The apt
# check runs again so that a machine set up before libgtest-dev joined APT_PACKAGES gets it.
cpp-test: $(STAMPS)/apt
	@$(APT_ENSURE)
	mkdir -p build
	cmake -S . -B build/cpp-test -DCMAKE_BUILD_TYPE=Release -DSURFELCORE_BUILD_TESTS=ON \
	  -DSURFELCORE_BUILD_PYTHON=OFF > build/cpp-test.configure.log || { cat build/cpp-test.configure.log; exit 1; }
	cmake --build build/cpp-test -j2
	ctest --test-dir build/cpp-test --output-on-failure

# What users get from PyPI: sdist -> wheel built from the sdist -> fresh venv without extras
# (NumPy only) -> make_surfels runs, and a feature that needs an extra names it in one line.
install-check: setup
	rm -rf build/install-check && mkdir -p build/install-check
	$(BIN)/python -m build --sdist --no-isolation --outdir build/install-check . > build/install-check/sdist.log
	$(BIN)/pip wheel -q --no-build-isolation --no-deps -w build/install-check build/install-check/surfelcore-*.tar.gz
	$(PY) -m venv build/install-check/venv
	build/install-check/venv/bin/pip install -q numpy
	build/install-check/venv/bin/pip install -q --no-deps build/install-check/surfelcore-*.whl
	cd build/install-check && venv/bin/python -c "import surfelcore._core as c, surfelcore; print('wheel ok:', surfelcore.__file__, c.build_info())"
	build/install-check/venv/bin/surfelcore --version
	cd build/install-check && venv/bin/python -c "import numpy as np, surfelcore; \
	  s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-20, 20, (5000, 3))); \
	  print('make_surfels without extras:', len(s), 'surfels')"
	cd build/install-check && venv/bin/python -c "import surfelcore.nn" 2>&1 | tail -1 | grep "pip install 'surfelcore\[nn\]'"
	build/install-check/venv/bin/python -m zipfile -l build/install-check/surfelcore-*.whl | grep -q "surfelcore/nn/weights/surfelregnet-v3.pt"
	@echo "wheel ships the bundled weights"

lint:
	$(BIN)/ruff check python tests benchmarks
	$(BIN)/ruff format --check python tests benchmarks

format:
	$(BIN)/ruff format python tests benchmarks
	$(BIN)/ruff check --fix python tests benchmarks
	command -v clang-format >/dev/null && clang-format -i cpp/surfelcore/*.[ch]pp bindings/*.[ch]pp || true

clean:
	rm -rf build dist $(STAMPS) out
