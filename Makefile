SHELL := /bin/bash
.PHONY: setup test demo clean

# Creates .venv with the pinned packages and builds lprf_interfaces; a no-op when up to date.
setup:
	@bash tools/setup.sh

# The linter first (pyproject.toml), then the test files spread over pytest-xdist workers, one per core (at
# most 4): each file stays on one worker, so its module fixtures (rendered scenes) are made once.
test: setup
	@source tools/env.sh && ruff check . && python -m pytest --numprocesses=auto --maxprocesses=4 --dist=loadfile

demo: setup
	@bash tools/demo.sh

clean:
	rm -rf build install log out
