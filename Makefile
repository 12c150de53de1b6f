# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# Each installs the system packages and the virtual environment it needs.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
APT_PKGS := libzbar0 libusb-1.0-0 hdf5-tools

.PHONY: test demo sysdeps venv bench clean fixtures

sysdeps:
	@missing=""; for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing" >&2; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing >&2; \
	fi

$(STAMP): pyproject.toml
	@[ -x $(VPY) ] || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

venv: sysdeps $(STAMP)

test: venv
	$(VPY) -m pytest -q

demo: venv
	$(VENV)/bin/rigd demo

bench: venv
	$(VPY) bench/session_write.py

clean:
	rm -rf $(VENV) build *.egg-info
