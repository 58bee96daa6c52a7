# The two commands of the README: `make run` and `make test`. Each bootstraps .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test test-vcan lint bench soak clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/trundle run $(ARGS)

# The VM the SocketCAN tests run in on a kernel without vcan (tests/support/vcan_vm.py: QEMU from apt and a Debian
# kernel, cached) is fetched and built in the background while the venv installs: on a clean machine both are downloads.
# tests/test_vcan.py waits for that build (a lock in the cache) instead of starting its own.
# Two workers, one module to a worker at a time (tests/conftest.py orders them): the end-to-end tests spend much of
# their time waiting on a real-time robot, so a second one beside it uses the core it leaves idle.
PYTEST_WORKERS ?= 2
test:
	@$(PYTHON) -m tests.support.vcan_vm --build & vm=$$!; \
	$(MAKE) --no-print-directory $(STAMP) && $(VENV)/bin/ruff check . && $(PY) -m pytest -n $(PYTEST_WORKERS) --dist loadscope $(PYTEST_ARGS); \
	rc=$$?; wait $$vm; exit $$rc

# The SocketCAN suite alone: natively when this kernel has vcan, else in a QEMU VM (tests/support/vcan_vm.py says
# which); under software emulation its realtime tests skip, saying why. No hypothesis plugin: slow to import in a VM.
test-vcan: $(STAMP)
	$(PY) -m tests.support.vcan_vm --timeout 900 -- $(abspath $(PY)) -m pytest tests/vcan -p no:cacheprovider -p no:hypothesispytest $(PYTEST_ARGS)

# Speed targets: figures printed as ratios against a baseline measured in the same run (not timed unit tests).
bench: $(STAMP)
	$(PY) -m bench $(BENCH)

# Not part of `make test`: one stack driven back and forth between goals for SOAK_S seconds, judged on RSS growth,
# file descriptors, deadline misses and message loss (bench/soak.py); the table is printed, runs/soak/soak.json kept.
SOAK_S ?= 600
soak: $(STAMP)
	$(PY) -m bench soak --duration $(SOAK_S) $(SOAK_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
