# Two commands from a fresh clone:  `make demo`  and  `make test`.
# Each creates .venv on first use and installs the project (CPU torch through
# constraints-cpu.txt); re-runs skip the install unless pyproject.toml changed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench install clean

$(STAMP): pyproject.toml constraints-cpu.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints-cpu.txt -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/sagmcs env rollout --preset paper --policy greedy --episodes 8 --render out/demo.gif

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/sagmcs bench env --preset paper --num-envs 16,64,256

clean:
	rm -rf $(VENV) out .pytest_cache
