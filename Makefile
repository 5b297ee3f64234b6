SHELL := /bin/bash
.PHONY: setup test test-fast demo clean

# Creates .venv with the pinned packages and builds lprf_interfaces; a no-op when up to date.
setup:
	@bash tools/setup.sh

# The linter and the format check first (pyproject.toml); then the in-process tests, their files spread over pytest-xdist workers,
# one per core (at most 4; a file stays on one worker, so its rendered scenes are made once); then the tests
# that run a ROS graph of processes (marker graph), one at a time.
test: setup
	@source tools/env.sh && ruff check . && ruff format --check . \
	  && python -m pytest -m "not graph" --numprocesses=auto --maxprocesses=4 --dist=loadfile \
	  && python -m pytest -m graph

# The linter and the quick in-process tests only (neither marker graph nor slow): under a minute, for the
# edit-test loop. make test runs everything.
test-fast: setup
	@source tools/env.sh && ruff check . && ruff format --check . \
	  && python -m pytest -m "not graph and not slow" --numprocesses=auto --maxprocesses=4 --dist=loadfile

demo: setup
	@bash tools/demo.sh

clean:
	rm -rf build install log out
