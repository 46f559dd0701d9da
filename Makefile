# afmgen: the two commands of the README are `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install generate test demo bench clean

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

test: install
	$(BIN)/python -m pytest -q

demo: install generate
	$(BIN)/python examples/demo.py

bench: install
	$(BIN)/python bench/speed.py

clean:
	rm -rf out
