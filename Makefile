# Two commands do everything on a fresh machine: `make demo` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PAM := $(VENV)/bin/pam
WS := pam_ws
SRC_FILES := $(shell find $(WS)/src -type f \( -name '*.py' -o -name '*.xml' -o -name '*.cfg' -o -name '*.yaml' -o -name '*.csv' -o -name '*.msg' -o -name '*.json' \) -not -path '*/__pycache__/*' 2>/dev/null)
PYTEST_ARGS ?=

.PHONY: setup venv build test demo bench clean distclean firmware pic-tools

WS_CLIENT := tests/ws_client

setup: pic-tools $(VENV)/.deps-stamp $(WS)/install/.build-stamp $(PAM) $(WS_CLIENT)/node_modules/.npm-stamp

# The venv: pinned dependencies, reinstalled only when requirements.txt changes.
$(VENV)/.deps-stamp: requirements.txt
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; Python 3.11 is required" >&2; exit 1; }
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt 2>&1 | grep -v "^WARNING: Location" || true
	@$(PY) -c "import rclpy, numpy, scipy, control, serial, mcap, mcap_ros2, yaml, matplotlib, websockets, google.protobuf, foxglove_schemas_protobuf, tqdm" \
	  || { echo "error: dependencies did not install into $(VENV); see pip output above" >&2; exit 1; }
	@touch $@

# colcon build of the workspace (symlink install: edits to sources need no rebuild).
$(WS)/install/.build-stamp: $(VENV)/.deps-stamp $(SRC_FILES)
	cd $(WS) && flock /tmp/pam-colcon-$(shell id -u).lock env AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) PATH=$(CURDIR)/$(VENV)/bin:$$PATH \
	  $(CURDIR)/$(VENV)/bin/colcon build --symlink-install --event-handlers console_cohesion- summary- \
	  > $(CURDIR)/$(WS)/colcon-build.log 2>&1 \
	  || { cat $(CURDIR)/$(WS)/colcon-build.log; echo "error: colcon build failed" >&2; exit 1; }
	@touch $@

$(PAM): scripts/pam $(VENV)/.deps-stamp
	install -m 755 scripts/pam $@

# The bridge tests' foxglove.websocket.v1 client (@foxglove/ws-protocol + ws, pinned by the lock).
$(WS_CLIENT)/node_modules/.npm-stamp: $(WS_CLIENT)/package.json $(WS_CLIENT)/package-lock.json
	@command -v npm >/dev/null || { echo "error: npm not found; node >= 18 and npm are needed for the bridge's test client ($(WS_CLIENT))" >&2; exit 1; }
	cd $(WS_CLIENT) && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

# The PIC toolchain (Debian packages): gputils builds the firmware, gpsim runs its tests.
pic-tools:
	@if ! command -v gpasm >/dev/null || ! command -v gpsim >/dev/null; then \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gputils gpsim; \
	  elif sudo -n true 2>/dev/null; then sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gputils gpsim; \
	  else echo "error: gputils and gpsim are needed; run: sudo apt-get install -y gputils gpsim" >&2; exit 1; fi; \
	fi

# The PIC16F877A firmware: firmware/build/pam_v2_4mhz.hex (9600 baud) and pam_v2_20mhz.hex.
firmware: pic-tools
	$(MAKE) -C firmware all

# Runs CMD inside the workspace environment (what `source install/setup.bash` gives).
IN_WS = PAM_REPO=$(CURDIR) && source scripts/workspace-env.bash &&

# pytest.ini's testpaths: every package's lint tests (pam_ws/src/*/test), then tests/.
test: setup firmware
	$(IN_WS) python -m pytest $(PYTEST_ARGS)

demo: setup
	$(PAM) demo

bench: setup
	$(IN_WS) python bench/run.py $(BENCH_ARGS)

clean:
	rm -rf firmware/build $(WS)/build $(WS)/install $(WS)/log $(WS)/colcon-build.log

distclean: clean
	rm -rf $(VENV)
