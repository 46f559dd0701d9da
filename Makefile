# afmgen: the two commands of the README are `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install tools generate test demo bench clean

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

test: install tools
	$(BIN)/python -m pytest -q

demo: install generate
	$(BIN)/python examples/demo.py

bench: install
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	$(BIN)/afmgen bench

clean:
	rm -rf out
