# The two quick-start commands: `make demo` (main job on the default scene) and `make test`.
.PHONY: setup demo test test-fast test-slow lint bench
export MUJOCO_GL ?= egl

# two workers (2 cores); a module's tests stay in one
PYTEST = .venv/bin/python -m pytest -n 2 --dist loadscope

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/skyscout explore --scene room

# fast tier first: a failure there stops before the flights, missions and campaigns of the slow tier
test: setup
	$(PYTEST) -m "not slow"
	$(PYTEST) -m slow

test-fast: setup
	$(PYTEST) -m "not slow"

test-slow: setup
	$(PYTEST) -m slow

lint: setup
	.venv/bin/ruff check src tests benchmarks
	.venv/bin/mypy src/skyscout

bench: setup
	.venv/bin/python benchmarks/run_all.py
