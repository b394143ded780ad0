# Two commands from a fresh clone:  `make demo`  and  `make test`.
# Each creates .venv on first use and installs the project (CPU torch through
# constraints-cpu.txt); re-runs skip the install unless pyproject.toml changed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

DEMO_RUN := runs/demo-$(shell date +%Y%m%d-%H%M%S)

.PHONY: demo env-demo test bench mutation install clean

$(STAMP): pyproject.toml constraints-cpu.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints-cpu.txt -e '.[test,deploy]'
	touch $(STAMP)

install: $(STAMP)

# A short distributed training of the tiny preset on a local Ray cluster (about two minutes on
# 2 cores), its evaluation table (32 episodes: 4 were too few to rank it against greedy), and a
# GIF of the trained policy.
demo: $(STAMP)
	$(BIN)/sagmcs train --preset tiny --set eval.episodes=32 --run-dir $(DEMO_RUN)
	$(BIN)/sagmcs render --checkpoint $(DEMO_RUN) --out out/demo.gif

# The environment alone: the greedy policy on the paper preset, metrics table and GIF.
env-demo: $(STAMP)
	$(BIN)/sagmcs env rollout --preset paper --policy greedy --episodes 8 --render out/env-demo.gif

# Tests run in a shuffled order (pytest-randomly) that TEST_SEED fixes: `make test TEST_SEED=2`
# runs another order; each must pass. Two xdist workers (TEST_WORKERS=0: one process): most
# Ray-cluster tests run one after another on one of them, the rest on the other, which then
# takes the last few Ray files (tests/conftest.py, pytest_collection_modifyitems).
TEST_SEED ?= 1
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -p randomly --randomly-seed=$(TEST_SEED) --durations=25 \
		-n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

# Mutation testing of the learning maths, replay and reward/physics ([tool.mutmut] in
# pyproject.toml; docs/testing.md has the score): slow (about 20 minutes on 2 cores), not part of CI.
mutation: $(STAMP)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check 'mutmut>=3.2,<4'
	$(BIN)/mutmut run --max-children 2; $(BIN)/mutmut results

bench: $(STAMP)
	$(BIN)/sagmcs bench env --preset paper --num-envs 16,64,256

clean:
	rm -rf $(VENV) out .pytest_cache
