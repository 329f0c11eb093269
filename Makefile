# Two commands do everything on a fresh clone: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-from-pyproject

.PHONY: run test bench vcan test-vcan clean help

help:
	@echo "make run    - set up .venv if needed, then the main job"
	@echo "make test   - set up .venv (and the console's browser test tools) if needed, then the test suite"
	@echo "make bench  - benchmarks (plant, control step, bus, firmware, HIL, console, the machine's latency)"
	@echo "make vcan   - create and bring up vcan0 (root, a kernel with the vcan module)"
	@echo "make test-vcan - the SocketCAN tests: natively if vcan0 works, else in a QEMU VM"

# (Re)create the venv from the pins in pyproject.toml whenever they change.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[sim,test]'
	@touch $@

# The main job: firmware and plant as processes on the CAN bus (vcan0 if up, else the fallback
# bus), lockstep, the default scenario; the metrics land in out/.
run: $(STAMP) console-deps
	@mkdir -p out
	$(PY) -m hil run --bus auto --mode lockstep --json out/run.json --log out/run.log --png out/run.png

test: $(STAMP) console-deps browser-deps
	$(PY) -m pytest

# The console's browser library (uPlot), from the npm registry into hil/console/static/node_modules
# (not committed). Without npm the console's page has no scope and its browser test skips, saying so.
CONSOLE_STAMP := hil/console/static/node_modules/.installed-from-package-json
.PHONY: console-deps browser-deps
console-deps: $(CONSOLE_STAMP)
$(CONSOLE_STAMP): hil/console/static/package.json
	@if command -v npm >/dev/null; then \
	  cd hil/console/static && npm install --no-audit --no-fund --loglevel=error && touch $(CURDIR)/$@; \
	else echo "npm not found: the console's scope library (uplot) is not installed; its browser test will skip"; fi

# $(call apt_install,COMMANDS,PACKAGES,WHAT SKIPS WITHOUT THEM): Debian's PACKAGES installed
# unless every one of COMMANDS is on the PATH (root and apt-get needed; the package lists are
# updated only if the first try fails); where that cannot be done, a line says what skips.
define apt_install
	@if $(foreach c,$(1),command -v $(c) >/dev/null &&) true; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing $(2) (apt), without which $(3)"; \
	  { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(2) >/dev/null 2>&1 \
	    || { apt-get update -qq >/dev/null 2>&1 && \
	         DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(2) >/dev/null; }; } \
	    || echo "apt-get could not install $(2): $(3)"; \
	else echo "$(1) not installed (needs root and apt-get): $(3)"; fi
endef

# Headless Chromium and its driver for the console's browser test.
browser-deps:
	$(call apt_install,chromium chromedriver,chromium chromium-driver,the browser test will skip)

bench: $(STAMP) bench-deps
	$(PY) -m benchmarks

# cyclictest (Debian's rt-tests) for benchmarks/bench_machine.py: what the machine allows a 1 kHz
# loop. Root and apt-get needed, else that benchmark skips, saying so.
.PHONY: bench-deps
bench-deps:
	$(call apt_install,cyclictest,rt-tests,bench_machine will skip)

# SocketCAN for HIL on a Linux PC. Needs root and a kernel with CAN (many containers, WSL and
# this project's CI machine have none: then the HIL runs use the fallback bus).
vcan:
	@if [ -e /sys/class/net/vcan0 ]; then ip link set up vcan0 && echo "vcan0 exists; set up"; exit 0; fi; \
	if [ "$$(id -u)" != 0 ]; then echo "make vcan: needs root (sudo make vcan)"; exit 1; fi; \
	if ! modprobe vcan 2>/dev/null; then \
	  echo "make vcan: this kernel ($$(uname -r)) cannot load the vcan module: no SocketCAN here."; \
	  echo "           HIL runs use the fallback bus (--bus auto picks it); 'make test-vcan' runs the"; \
	  echo "           SocketCAN tests in a small VM instead. See README, 'Buses'."; exit 1; fi; \
	ip link add dev vcan0 type vcan && ip link set up vcan0 && echo "vcan0 is up"

# The tests marked socketcan: natively where vcan0 works, else in a QEMU VM (hil/VCAN_VM.md).
# Collection runs on the host, so that the slow VM imports only the files holding such tests;
# hypothesis's pytest plugin is left out there (its import alone costs ~20-40 s in the VM). Timeouts are
# generous: under software emulation one end-to-end test has taken over 300 s (VM runs of 465-670 s).
test-vcan: $(STAMP)
	@$(PY) -m hil.vcan_vm --check >/dev/null 2>&1 || scripts/install-vcan-vm-deps.sh
	@files=$$($(PY) -m pytest -q --collect-only -m socketcan -p no:cacheprovider | sed -n 's/::.*//p' | sort -u); \
	[ -n "$$files" ] || { echo "make test-vcan: no test is marked socketcan" >&2; exit 5; }; \
	echo "make test-vcan: socketcan tests in" $$files; \
	$(PY) -m hil.vcan_vm --timeout 2400 -- $(PY) -m pytest -m socketcan -p no:cacheprovider -p no:hypothesispytest --timeout 1200 $$files

# Mutation testing of the modules that decide what reaches the valve (mutation/README.md): a score
# per module and the surviving mutants, written to mutation/REPORT.txt. Not part of `make test`.
# MODULES="firmware_py/supervisor.py ..." mutates only those; their results replace theirs in
# mutation/RESULTS.json (each module's last result), and REPORT.txt is made again from it for every
# module of mutation/config.toml. Work directories: mutation/.work (not committed).
.PHONY: mutation
MUTATION_STAMP := $(VENV)/.installed-mutation-from-pyproject
$(MUTATION_STAMP): pyproject.toml $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[sim,test,mutation]'
	@touch $@

mutation: $(MUTATION_STAMP)
ifdef MODULES
	$(PY) mutation/run.py --modules $(MODULES) || [ $$? -eq 1 ]
	$(PY) mutation/run.py --score-only --report mutation/REPORT.txt
else
	$(PY) mutation/run.py --report mutation/REPORT.txt
endif

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .hypothesis
