SHELL := /bin/bash
.PHONY: setup test demo clean

# Creates .venv with the pinned packages and builds lprf_interfaces; a no-op when up to date.
setup:
	@bash tools/setup.sh

test: setup
	@source tools/env.sh && python -m pytest

demo: setup
	@bash tools/demo.sh

clean:
	rm -rf build install log out
