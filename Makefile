# rtlib — the two commands a new user needs: `make demo` and `make test`.
# Both create and fill the virtual environment in .venv when it is missing or stale.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean venv library-biped3 library-biped3-mm library-biped3-fb library-biped3-mm-fb library-kr5-robust library-kr5-mm library-atlas15 library-atlas15-terminal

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

# --- libraries -----------------------------------------------------------------------
# A certified robust biped3 library (MCP with θ(t) rounds: the online robust RHC problem and
# solver of the scenarios biped3-s1…s4), grown by `rtlib grow` from closed-loop rollouts of
# S1–S4 (each scenario itself, then perturbed: initial-state offsets, sine, pushes, mass
# offsets). Resumable: re-running the target goes on where it stopped (docs/grow.md).
# A smaller one: make library-biped3 B3_NAME=biped3-robust-small B3_ROLLOUTS=8 B3_POINTS=40 B3_ROUNDS=3 B3_QUALITY=2
# Stored without KKT sensitivities by default (served by idw and nearest): on some states the
# sensitivity of the MCP game still falls back to a dense least-squares solve that takes longer
# than the solve itself (docs/grow.md, docs/benchmarks.md).
# With them (tangent interpolation): B3_FLAGS=--sensitivity
B3_DB       ?= build/biped3.sqlite
B3_NAME     ?= biped3-robust
B3_ROUNDS   ?= 5
B3_ROLLOUTS ?= 24
B3_POINTS   ?= 150
B3_QUALITY  ?= 4
B3_WORKERS  ?= 2
B3_FLAGS    ?= --no-sensitivity
B3_WORST    := build/worst_case
# The report's stored S3/S4 worst-case signal (an exchange solve of minutes otherwise), copied
# where rtlib grow may add its own.
$(B3_WORST)/biped3-ccb92935216b9668.json: docs/results/worst_case/biped3-ccb92935216b9668.json
	@mkdir -p $(B3_WORST)
	cp $< $@

library-biped3: $(STAMP) $(B3_WORST)/biped3-ccb92935216b9668.json
	@mkdir -p $(dir $(B3_DB))
	nice -n 5 $(VENV)/bin/rtlib grow --scenario biped3-s1,biped3-s2,biped3-s3,biped3-s4 --robust --around-scenario \
	    --db $(B3_DB) --name $(B3_NAME) --solver-options '{"certify_jit": true}' \
	    --low=-0.4,-0.6,-0.5,-4,-4,-4 --high=0.4,0.6,0.5,4,4,4 --state-scale 0.1,0.1,0.1,0.5,0.5,0.5 \
	    --seed-controller nominal-rhc --rounds $(B3_ROUNDS) --rollouts $(B3_ROLLOUTS) --duration 3 \
	    --x0-spread 0.1 --push 20 --push-growth 1.5 --sine-amplitude 30 --mass-offset 5 \
	    --min-distance 0.25 --max-points $(B3_POINTS) --pick farthest --quality-sample $(B3_QUALITY) \
	    --workers $(B3_WORKERS) --worst-case-dir $(B3_WORST) $(B3_FLAGS)

# The same family's certified library of *feedback* min–max plans (the fb-const setting of
# docs/findings/biped3-robust-rhc.md: MCP, θ constant, γ = 5, 10 × 7 LGL, u = v + K(x − x̄) with
# K the LQR gain): keyed by the plant state, played by library-rhc as v + K(x − x̄). Resumable;
# build time and size in docs/grow.md.
# The box is wider in q than library-biped3's: S1 swings q1 to 0.6 rad.
FB_NAME     ?= biped3-fb-wide
FB_ROUNDS   ?= 1
FB_ROLLOUTS ?= 8
FB_POINTS   ?= 48
FB_QUALITY  ?= 2
FB_LOW      ?= -0.7,-1.0,-0.8,-4,-4,-4
FB_HIGH     ?= 0.7,1.0,0.8,4,4,4
library-biped3-fb: $(STAMP) $(B3_WORST)/biped3-ccb92935216b9668.json
	@mkdir -p $(dir $(B3_DB))
	nice -n 5 $(VENV)/bin/rtlib grow --scenario biped3-s1,biped3-s2,biped3-s3,biped3-s4 --robust --around-scenario \
	    --db $(B3_DB) --name $(FB_NAME) --problem '{"feedback": {"gain": "lqr", "r_scale": 1.0}}' \
	    --solver-options '{"theta_class": {"kind": "constant"}}' \
	    --low=$(FB_LOW) --high=$(FB_HIGH) --state-scale 0.1,0.1,0.1,0.5,0.5,0.5 \
	    --seed-controller nominal-rhc --rounds $(FB_ROUNDS) --rollouts $(FB_ROLLOUTS) --duration 3 \
	    --x0-spread 0.1 --push 20 --push-growth 1.5 --sine-amplitude 30 --mass-offset 5 \
	    --min-distance 0.25 --max-points $(FB_POINTS) --pick farthest --quality-sample $(FB_QUALITY) \
	    --workers $(B3_WORKERS) --worst-case-dir $(B3_WORST) --no-sensitivity

# The two-model (mm_filter) robust library over a Sobol set of its 6-D (plant-state) domain; a documented
# attempt: the two-model MCP does not converge on most states (failures are stored as failed).
library-biped3-mm: $(STAMP)
	@mkdir -p build
	nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-biped3-mm.toml

# The two-model library in feedback min–max form (certifies where the open-loop game does not).
library-biped3-mm-fb: $(STAMP)
	@mkdir -p build
	nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-biped3-mm-fb.toml

# A design variant of it: configs/library-biped3-mm-fb-<variant>.toml, e.g. `make library-biped3-mm-fb-4hz`.
library-biped3-mm-fb-%: $(STAMP)
	@mkdir -p build
	nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-biped3-mm-fb-$*.toml

# The certified robust kr5 library of the circle-tracking task (configs/library-kr5-robust.toml):
# its points are the 63 replan states of one revolution (t = 0–6.2 s) of the scenarios' online
# robust RHC in S1 (recorded once into build/), then precomputed (resumable).
KR5_POINTS := build/kr5-robust-points.npy
$(KR5_POINTS): | $(STAMP)
	@mkdir -p build
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 nice -n 5 $(PY) -m clients.sim.kr5_library \
	    --scenarios kr5-s1 --duration 6.3 --controller robust-rhc --out $@

library-kr5-robust: $(KR5_POINTS)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-kr5-robust.toml

# Its two-model (mm_filter, γ = 15) counterpart on the same points (configs/library-kr5-mm.toml).
library-kr5-mm: $(KR5_POINTS)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-kr5-mm.toml

# Counterparts for a controller that assumes 2 or 3 g, the same points
# (configs/library-kr5-robust-g2.toml, -g3.toml, library-kr5-mm-g2.toml): `make library-kr5-robust-g2`.
library-kr5-robust-g%: $(KR5_POINTS)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-kr5-robust-g$*.toml

library-kr5-mm-g%: $(KR5_POINTS)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-kr5-mm-g$*.toml

# The atlas15 push-recovery libraries (configs/library-atlas15-robust.toml, -nominal.toml), in
# two rounds of points (each recorded once into build/): the quiet stand and 12 states 2–100 ms
# after forward torso pushes under atlas-lqr-sole, robust (exchange) plans of them; then 8 states
# 50–200 ms after pushes of 42.5 and 47.5 N·s under atlas-library-rhc-sole on that library
# appended, and robust and nominal plans of all 21 (resumable).
ATLAS_POINTS := build/atlas15-points.npy
ATLAS_POINTS_2 := build/atlas15-points-2.npy
ATLAS_ENV := OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
$(ATLAS_POINTS): | $(STAMP)
	@mkdir -p build
	$(ATLAS_ENV) $(PY) -m clients.sim.atlas_points --impulses 10 20 30 37.5 --delays 0.002 0.05 0.1 --out $@

$(ATLAS_POINTS_2): $(ATLAS_POINTS)
	$(ATLAS_ENV) nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-atlas15-robust.toml --grid points:$<
	$(ATLAS_ENV) $(PY) -m clients.sim.atlas_points --grow $< --controller atlas-library-rhc-sole \
	    --db build/atlas15.sqlite --library atlas15-robust --serve-uncertified \
	    --impulses 42.5 47.5 --delays 0.05 0.1 0.15 0.2 --out $@

library-atlas15: $(ATLAS_POINTS_2)
	$(ATLAS_ENV) nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-atlas15-robust.toml
	$(ATLAS_ENV) nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-atlas15-nominal.toml

# The same 21 points and problems with the stand's Riccati terminal cost (atlas15 option
# `terminal`), robust plans of the first 13 points first, then of all 21 (resumable).
library-atlas15-terminal: $(ATLAS_POINTS_2)
	$(ATLAS_ENV) nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-atlas15-nominal-terminal.toml
	$(ATLAS_ENV) nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-atlas15-robust-terminal.toml \
	    --grid points:$(ATLAS_POINTS)
	$(ATLAS_ENV) nice -n 5 $(VENV)/bin/rtlib precompute --config configs/library-atlas15-robust-terminal.toml
