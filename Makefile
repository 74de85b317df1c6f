# The two quick-start commands: `make demo` (main job on the default scene) and `make test`.
.PHONY: setup demo test bench
export MUJOCO_GL ?= egl

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/skyscout explore --scene room

test: setup
	.venv/bin/python -m pytest -n 2 --dist loadscope  # two workers (2 cores); a module's tests stay in one

bench: setup
	.venv/bin/python benchmarks/run_all.py
