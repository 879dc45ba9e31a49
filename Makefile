# hippo3d — the two commands of a fresh machine: `make demo` and `make test`.
# Each first installs what a fresh Debian machine lacks (through apt, only when missing), then runs.

SHELL := /bin/bash
CARGO ?= cargo
# Debian packages the build needs: OpenCV and libclang for the vision front end's bindings, pkg-config,
# fontconfig/freetype with a font for the plots' text, and GStreamer's base and good plugins for camera pipelines
# (videotestsrc in the tests; udpsrc/rtph264depay for a BlueROV2's camera stream); Python with venv for the test
# that checks the dive log against Foxglove's published schemas.
APT_PACKAGES := libopencv-dev clang libclang-dev pkg-config libfontconfig1-dev libfreetype-dev fonts-dejavu-core \
	gstreamer1.0-plugins-base gstreamer1.0-plugins-good python3 python3-venv
# Foxglove's published protobuf schemas (the official generated classes, MIT) in a venv of their own, read by
# tests/foxglove_schemas.py from tests/dive_log.rs (which finds them here, or at HIPPO3D_PYTHON).
SCHEMAS_VENV := target/foxglove-schemas
SCHEMAS_PIP := foxglove-schemas-protobuf==0.4.0 protobuf==7.37.0

.PHONY: demo test deps test-deps bench fuzz fmt clippy

deps:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  SUDO=""; [ "$$(id -u)" -ne 0 ] && SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust (https://rustup.rs)"; exit 1; }

test-deps: deps
	@$(SCHEMAS_VENV)/bin/python3 -c "import foxglove_schemas_protobuf" 2>/dev/null || { \
	  echo "installing Foxglove's schemas into $(SCHEMAS_VENV)"; \
	  python3 -m venv $(SCHEMAS_VENV) && $(SCHEMAS_VENV)/bin/pip install -q $(SCHEMAS_PIP); }

# A simulated pipeline-inspection dive end to end (generated once, then reused): MCAP, plot, table.
demo: deps
	$(CARGO) build --release --locked --workspace
	./target/release/hippo3d demo --scenario sitl/scenarios/pipeline.toml --out demo

test: test-deps
	$(CARGO) build --release --locked --workspace --all-targets
	$(CARGO) test --release --locked --workspace

bench: deps
	$(CARGO) bench --locked -p hippo3d-core --bench pose_cells
	$(CARGO) bench --locked -p hippo3d --bench vision

# The fuzz targets (fuzz/README.md), each for FUZZ_SECONDS, one after the other, growing fuzz/corpus/ (minimise with
# `cargo fuzz cmin` before committing). Nightly Rust and cargo-fuzz; no sanitizer (safe Rust: libFuzzer's coverage
# still works), debug assertions and overflow checks on. Not part of `make test`, which replays the corpus and the
# regression inputs on stable (tests/fuzz_corpus.rs).
FUZZ_SECONDS ?= 600
FUZZ_TARGET_DIR ?= $(CURDIR)/target/fuzz
FUZZ_BUILD := -s none --codegen-units 16
FUZZ_LIMITS := -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=1024 -print_final_stats=1
FUZZ_TARGETS := frame_splitter:4096 tlog:8192 water_linked:4096 params:16384 companion:4096 map_file:65536

fuzz: deps
	@$(CARGO) +nightly --version >/dev/null 2>&1 || { echo "make fuzz needs Rust nightly (rustup toolchain install nightly)"; exit 1; }
	@$(CARGO) fuzz --version >/dev/null 2>&1 || $(CARGO) install --locked cargo-fuzz
	CARGO_TARGET_DIR=$(FUZZ_TARGET_DIR) $(CARGO) +nightly fuzz build $(FUZZ_BUILD)
	@set -e; for t in $(FUZZ_TARGETS); do \
	  name=$${t%%:*}; len=$${t##*:}; echo "== fuzz $$name: $(FUZZ_SECONDS) s, inputs up to $$len bytes"; \
	  CARGO_TARGET_DIR=$(FUZZ_TARGET_DIR) $(CARGO) +nightly fuzz run $(FUZZ_BUILD) $$name -- \
	    -max_total_time=$(FUZZ_SECONDS) -max_len=$$len $(FUZZ_LIMITS); \
	done

fmt:
	$(CARGO) fmt --all

clippy:
	$(CARGO) clippy --all-targets --workspace -- -D warnings
