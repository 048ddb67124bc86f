# Saucer HIL. `make demo` and `make test` bootstrap everything on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export MAVLINK20 := 1
# keep Rerun's analytics off and its config out of the home folder during tests
export RERUN_ANALYTICS := 0

.PHONY: all demo test lint bench fuzz sysdeps clean

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

# System packages the tests need: socat for the virtual serial pair.
sysdeps:
	@command -v socat >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing socat (apt-get)"; \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq socat >/dev/null; \
	  else echo "socat missing and not root: the serial-link tests will be skipped"; fi; }

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP) sysdeps lint
	$(BIN)/pytest -q

demo: $(STAMP)
	$(BIN)/hil-demo $(DEMO_ARGS)

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

FUZZ_FRAMES ?= 1000000
fuzz: $(STAMP)
	$(BIN)/python -m hil.fuzz --frames $(FUZZ_FRAMES)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
