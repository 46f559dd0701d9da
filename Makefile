# afmgen: the two commands of the README are `make demo` and `make test`; `make report` is the full report.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install tools fw-tools firmware generate test demo report bench clean

# Idempotent: creates .venv at the repo root and installs afmgen (editable) once, and
# again only when pyproject.toml changes.
install: $(STAMP)
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

generate: install
	$(BIN)/afmgen generate

# C tooling for the safety tests (sanitizers, libFuzzer, cppcheck), from Debian's packages.
tools:
	@if command -v clang >/dev/null && command -v cppcheck >/dev/null \
	    && ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a >/dev/null 2>&1; then :; \
	else apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq clang libclang-rt-dev cppcheck >/dev/null \
	    || echo "make tools: could not install clang/cppcheck; the safety tests will fail and say so"; fi

# Cross toolchain and emulator for the firmware checks (Cortex-M4 build, qemu run), from Debian.
fw-tools:
	@if command -v arm-none-eabi-gcc >/dev/null && command -v arm-none-eabi-size >/dev/null \
	    && command -v qemu-system-arm >/dev/null; then :; \
	else apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	    gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm >/dev/null \
	    || echo "make fw-tools: could not install gcc-arm-none-eabi/qemu-system-arm; the firmware tests will fail and say so"; fi

# The firmware controller library's checks (also part of `make test`), then the table of
# sizes, instruction counts, float-vs-double errors and stable sample periods.
firmware: install tools fw-tools
	$(BIN)/python -m pytest -q tests/test_firmware.py
	$(BIN)/python -m afmgen.tools.fwcheck

test: install tools fw-tools
	$(BIN)/ruff check afmgen tests examples
	$(BIN)/python -m pytest -q -n auto --dist loadfile

# The main job in under two minutes on two cores (no system packages): the scenarios, one scan,
# one small sweep, the claims table and the figures (examples/demo.py).
demo: install generate
	$(BIN)/python examples/demo.py

# The full report: the design's assumptions checked (out/verify/), then out/report.md with the
# region of attraction, the robustness sweeps (a 1000-run Monte Carlo) and the imaging section.
report: install generate
	$(BIN)/afmgen verify --out out/verify
	$(BIN)/afmgen report --out out

bench: install
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	$(BIN)/afmgen bench

clean:
	rm -rf out
