# Two commands on a fresh machine (Python 3.11, gcc, cmake): `make demo` and `make test`.
# The virtual environment lives in .venv/ in the checkout; .venv/bin/mapless is the command.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SOURCES := pyproject.toml CMakeLists.txt $(wildcard plant/csrc/*.c plant/csrc/*.h plant/envsrc/*.c plant/envsrc/*.h)

.PHONY: install demo test bench clean

$(STAMP): $(SOURCES)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mapless demo --out out/demo

# ruff: the lint rules of pyproject.toml's [tool.ruff.lint]; `ruff format` is not run (the code's
# aligned continuation lines are not its style)
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/mapless bench plant --json out/bench-plant.json

clean:
	rm -rf build out
