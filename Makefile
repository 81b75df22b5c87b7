# navq front door: `make demo` and `make test` set everything up from a fresh clone.
# Re-running is fast: each step below is a stamp file that only reruns when its inputs change.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check
BUILD  := build
STAMPS := $(VENV)/.stamps

MSG_SOURCES := $(wildcard msgs_spec/msg/*.msg msgs_spec/srv/*.srv) msgs_spec/CMakeLists.txt msgs_spec/package.xml
PKG_SOURCES := setup.py setup.cfg package.xml resource/navq_ros $(wildcard config/*.yaml) $(wildcard launch/*.py) \
               $(wildcard checkpoints/*/*.pt checkpoints/*/MANIFEST.md) \
               $(shell find navq_core navq_ros -name '*.py' 2>/dev/null)

# The ROS wheels' Python bootstrapper needs no sourcing; cmake needs the venv as the ament prefix.
ROS_ENV := AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) PATH=$(CURDIR)/$(VENV)/bin:$$PATH

.PHONY: all setup test test-fast demo bench lock clean distclean help

help:
	@echo "make demo   - set up, then run navq's main job on the embedded synthetic houses"
	@echo "make test   - set up, then run the whole test suite"
	@echo "make setup  - only create .venv, install pinned deps, build navq_msgs, install navq"
	@echo "make bench  - run 'navq bench' (JSON)"
	@echo "make lock   - re-pin requirements/constraints.txt from the current venv"
	@echo "make clean  - remove build outputs;  make distclean - also the venv"

all: setup
setup: $(STAMPS)/package

$(PY):
	$(PYTHON) -m venv $(VENV)
	mkdir -p $(STAMPS)

# pip's log goes to a file and its tail is shown on failure: a pipe into grep would hide pip's exit status, and
# a half-installed venv (a full disk, a registry hiccup) then fails much later with a misleading cmake error.
$(STAMPS)/deps: requirements/base.txt requirements/dev.txt requirements/constraints.txt | $(PY)
	$(PY) scripts/check_disk.py $(VENV)
	mkdir -p $(BUILD)
	$(PIP) install -q -r requirements/dev.txt -c requirements/constraints.txt > $(BUILD)/pip.log 2>&1 \
	  || { grep -v "^WARNING: Location" $(BUILD)/pip.log | tail -40; echo "make setup: pip install failed (log: $(BUILD)/pip.log)"; exit 1; }
	$(PIP) check
	$(PY) scripts/fix_ros_cmake.py $(VENV)
	@mkdir -p $(STAMPS) && touch $@

$(STAMPS)/msgs: $(STAMPS)/deps $(MSG_SOURCES)
	rm -rf $(BUILD)/navq_msgs && mkdir -p $(BUILD)
	$(ROS_ENV) cmake -S msgs_spec -B $(BUILD)/navq_msgs -DCMAKE_INSTALL_PREFIX=$(CURDIR)/$(VENV) \
	    -DBUILD_TESTING=OFF -DPython3_EXECUTABLE=$(CURDIR)/$(PY) -DCMAKE_BUILD_TYPE=Release > $(BUILD)/navq_msgs.log 2>&1 \
	  || { tail -40 $(BUILD)/navq_msgs.log; exit 1; }
	$(ROS_ENV) cmake --build $(BUILD)/navq_msgs -j2 >> $(BUILD)/navq_msgs.log 2>&1 || { tail -40 $(BUILD)/navq_msgs.log; exit 1; }
	$(ROS_ENV) cmake --install $(BUILD)/navq_msgs >> $(BUILD)/navq_msgs.log 2>&1 || { tail -40 $(BUILD)/navq_msgs.log; exit 1; }
	@touch $@

# A regular (not editable) install: pip's editable mode skips data_files, and the ament
# index marker, package.xml and lib/navq_ros/ executables are what `ros2 run` resolves.
$(STAMPS)/package: $(STAMPS)/msgs $(PKG_SOURCES)
	$(PIP) install -q --no-deps --no-build-isolation --force-reinstall . > $(BUILD)/pip_navq.log 2>&1 \
	  || { grep -v "^WARNING: Location" $(BUILD)/pip_navq.log | tail -40; echo "make setup: installing navq failed (log: $(BUILD)/pip_navq.log)"; exit 1; }
	rm -rf $(BUILD)/lib $(BUILD)/bdist.* navq.egg-info
	@touch $@

# The suite in TEST_WORKERS processes (pytest-xdist), a test file per worker at a time
# (--dist loadfile: a module's fixtures, e.g. a colcon build or a bring-up, are made once).
# Many tests wait on ROS processes or subprocesses, so two workers pay off even on two cores;
# every worker's ROS tests claim their own DDS domain (tests/ros/conftest.py). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2
PYTEST := $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test: setup
	$(PYTEST) --durations=30

test-fast: setup
	$(PYTEST) -m "not slow"

demo: setup
	$(VENV)/bin/navq demo

bench: setup
	$(VENV)/bin/navq bench

lock: $(STAMPS)/deps
	(echo "# Exact versions of every package in the venv (pip freeze of a fresh 'make' on Python 3.11)."; \
	 echo "# Regenerate: make lock"; $(PIP) freeze --exclude-editable) > requirements/constraints.txt

clean:
	rm -rf $(BUILD) *.egg-info $(STAMPS)/msgs $(STAMPS)/package

distclean: clean
	rm -rf $(VENV)
