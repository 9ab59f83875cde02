# The two commands (see README):  make demo   |   make test
# Everything else here is what those two need.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
CORES  ?= $(shell nproc)

.PHONY: all venv core sanitize demo test test-fast test-asan test-setup fuzz bench gallery lint clean

all: venv core

$(VENV)/.stamp: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@
venv: $(VENV)/.stamp

core:
	$(MAKE) -C core
sanitize:
	$(MAKE) -C core sanitize

# The embedded demo: synthetic universe -> Time Machine, through the real Snakemake workflow.
demo: venv core
	$(PY) -m pipeline.demo --cores $(CORES)

# System packages the tests need (chromium, slurm-wlm, munge) when running as root; then pytest.
test-setup:
	bash tests/setup.sh
test: venv core sanitize test-setup
	$(VENV)/bin/pytest -q -ra --durations=30
	$(MAKE) test-asan
test-fast: venv core
	$(VENV)/bin/pytest -q -ra -m "not slow and not slurm and not browser"
# The core's tests again against the ASan/UBSan builds: portable (scalar paths), then AVX2
# (the raster's vector paths; skipped where the CPU lacks AVX2).
test-asan: venv sanitize
	GAEPSI_CORE=asan ASAN_OPTIONS=detect_leaks=0 LD_PRELOAD=$$($(CC) -print-file-name=libasan.so) \
	  $(VENV)/bin/pytest -q -ra tests/test_raster.py tests/test_raster_bounds.py tests/test_colormap.py tests/test_colour_rows.py tests/test_composite.py tests/test_png.py tests/test_remap.py tests/test_kernel.py tests/test_fuzz_core.py tests/test_interpolate.py -p no:cacheprovider
	GAEPSI_CORE=asan ASAN_OPTIONS=detect_leaks=0 LD_PRELOAD=$$($(CC) -print-file-name=libasan.so) \
	  $(VENV)/bin/pytest -q -ra tests/test_raster_levels.py -k "bit_identical or odd_plane or means or column" -p no:cacheprovider
	if grep -qw avx2 /proc/cpuinfo; then \
	  GAEPSI_CORE=asan-v3 ASAN_OPTIONS=detect_leaks=0 LD_PRELOAD=$$($(CC) -print-file-name=libasan.so) \
	  $(VENV)/bin/pytest -q -ra tests/test_raster.py tests/test_raster_bounds.py tests/test_fuzz_core.py "tests/test_raster_levels.py::test_column_and_rectangle_windows_equal_the_whole_render_byte_for_byte" -p no:cacheprovider; \
	else echo "test-asan: no AVX2 on this CPU, the asan-v3 build is not run"; fi

# The seeded fuzz suite at 20x its CI size (docs/reliability.md); the C core under ASan/UBSan too.
fuzz: venv core sanitize
	GAEPSI_FUZZ_SCALE=20 $(VENV)/bin/pytest -q -ra -m fuzz

bench: venv core
	$(PY) bench/run_all.py

gallery: venv core
	$(PY) bench/gallery.py

lint: venv
	$(VENV)/bin/snakemake --lint

clean:
	$(MAKE) -C core clean
	rm -rf results .snakemake
