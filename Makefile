# rtlib — the two commands a new user needs: `make demo` and `make test`.
# Both create and fill the virtual environment in .venv when it is missing or stale.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium) \
	    || echo "warning: chromium is not installed; the browser tests will be skipped" >&2
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@.ci/postgres || echo "warning: PostgreSQL is not installed; its tests will be skipped" >&2
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rtlib demo

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup --durations=15

bench: $(STAMP)
	$(PY) benchmarks/bench_optimizer.py
	$(PY) benchmarks/bench_robots.py
	$(PY) benchmarks/bench_precompute.py
	$(PY) benchmarks/bench_server.py
	$(PY) benchmarks/bench_interpolation.py

clean:
	rm -rf $(VENV) demo .pytest_cache
