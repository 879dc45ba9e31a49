# hippo3d — the two commands of a fresh machine: `make demo` and `make test`.
# Each first installs what a fresh Debian machine lacks (through apt, only when missing), then runs.

SHELL := /bin/bash
CARGO ?= cargo
# Debian packages the build needs: OpenCV and libclang for the vision front end's bindings, pkg-config,
# fontconfig/freetype with a font for the plots' text, and GStreamer's base and good plugins for camera pipelines
# (videotestsrc in the tests; udpsrc/rtph264depay for a BlueROV2's camera stream).
APT_PACKAGES := libopencv-dev clang libclang-dev pkg-config libfontconfig1-dev libfreetype-dev fonts-dejavu-core \
	gstreamer1.0-plugins-base gstreamer1.0-plugins-good

.PHONY: demo test deps bench fmt clippy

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

# A simulated pipeline-inspection dive end to end (generated once, then reused): MCAP, plot, table.
demo: deps
	$(CARGO) build --release --locked --workspace
	./target/release/hippo3d demo --scenario sitl/scenarios/pipeline.toml --out demo

test: deps
	$(CARGO) build --release --locked --workspace --all-targets
	$(CARGO) test --release --locked --workspace

bench: deps
	$(CARGO) bench --locked -p hippo3d-core --bench pose_cells
	$(CARGO) bench --locked -p hippo3d --bench vision

fmt:
	$(CARGO) fmt --all

clippy:
	$(CARGO) clippy --all-targets --workspace -- -D warnings
