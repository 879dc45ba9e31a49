# hippo3d — the two commands of a fresh machine: `make demo` and `make test`.
# Each first installs what a fresh Debian machine lacks (through apt, only when missing), then runs.

SHELL := /bin/bash
CARGO ?= cargo
# Debian packages the build needs: OpenCV and libclang for the vision front end's bindings, pkg-config, and
# fontconfig/freetype with a font for the plots' text.
APT_PACKAGES := libopencv-dev clang libclang-dev pkg-config libfontconfig1-dev libfreetype-dev fonts-dejavu-core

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

# Until the end-to-end dive demo lands, the demo is the paper's Case Study One: table and figure.
demo: deps
	$(CARGO) build --release --locked
	mkdir -p demo
	./target/release/hippo3d bench case-study-one --seeds 1-10 --plot demo/case-study-one.png
	@echo "figure: demo/case-study-one.png"

test: deps
	$(CARGO) build --release --locked --workspace --all-targets
	$(CARGO) test --release --locked --workspace

bench: deps
	$(CARGO) bench --locked --bench pose_cells

fmt:
	$(CARGO) fmt --all

clippy:
	$(CARGO) clippy --all-targets --workspace -- -D warnings
