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
	$(VPY) -m pip install -q -e '.[test,gc,scale]'  # gc: the GPL alpha-expansion reference, tests only; scale: dask (BSD)
	@touch $(STAMP)

venv: sysdeps $(STAMP)

test: venv
	$(VPY) -m pytest -q

demo: venv
	$(VENV)/bin/rigd demo

bench: venv
	@for b in bench/*.py; do echo "== $$b" >&2; $(VPY) $$b || exit 1; done

# Regenerate the recorded fixtures the fakes replay (each folder's README says how).
fixtures: venv
	$(VPY) -m drivers.colour.fake fixtures/colour
	$(VPY) -m drivers.depthcam.record synthetic fixtures/depthcam/planes.npz --frames 2
	$(VPY) -m drivers.o3d201.record --synthetic fixtures/o3d201/plane_box --frames 6
	$(VPY) -m drivers.o3d201.record --synthetic fixtures/o3d201/plane_box_moving --frames 6 \
	    --modulation-frequency 2 --plane-z 1.0 --box-z 0.7 --step-z -0.02
	$(VPY) fixtures/o3d201/make_sim_fixture.py fixtures/o3d201/sim_rig0 --seed 1 --rig 0 --frames 4
	$(VPY) -m drivers.trigger.record --out fixtures/trigger/dist_500mm_s_5s.jsonl --mode dist --interval 200 --duration-s 5
	$(VPY) -m drivers.trigger.record --out fixtures/trigger/time_50ms_flash2_fail.jsonl --mode time \
	    --interval 50000 --duration-s 1 --speed-mm-s 300 --flash-fail 2

clean:
	rm -rf $(VENV) build *.egg-info
