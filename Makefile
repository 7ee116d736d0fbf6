# The README's commands. Everything a fresh machine needs is set up from here.
CARGO ?= cargo

.PHONY: demo test lint setup setup-debian setup-debian-test bench experiments cluster figures fuzz soak
# System packages the build needs (ALSA headers for the microphone agent).
setup-debian:
	@scripts/setup-debian.sh build

# ...and what the tests need besides (Chromium, its WebDriver, iproute2).
setup-debian-test:
	@scripts/setup-debian.sh test

# ONNX Runtime's library (from the PyPI wheel) for the tests that run models,
# the Python clients of the interop tests, the dashboard's uPlot, and the
# Zenoh router (zenohd 1.10.2 from crates.io) of `make cluster`.
setup: setup-debian-test
	@scripts/setup.sh > /dev/null
	@scripts/setup-python.sh > /dev/null
	@scripts/setup-schemathesis.sh > /dev/null
	@scripts/setup-ui.sh
	@scripts/setup-zenohd.sh > /dev/null

# A local cluster as separate processes: zenohd, three inference workers,
# six simulated cells, a gateway, the autopilot (docs/deploy.md).
cluster: setup-debian
	scripts/cluster.sh $(ARGS)

# The embedded demo: four simulated cells, the inference service and the
# dashboard at http://127.0.0.1:8080/ in one process (Ctrl-C stops).
demo: setup-debian
	@scripts/setup-ui.sh
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" $(CARGO) run --locked -p pour-demo --bin pour-demo -- $(ARGS)

test: setup-debian-test
	@scripts/setup-ui.sh
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" POUR_PYTHONPATH="$$(scripts/setup-python.sh)" \
		POUR_SCHEMATHESIS="$$(scripts/setup-schemathesis.sh)" \
		$(CARGO) test --workspace --locked --no-fail-fast

# The fuzz test at ten times its CI count: 10^6 mutated payloads per key
# into the engine, the robot bridge, the gateway's view and every decoder,
# and every HTTP route by schemathesis, 200 examples per operation.
fuzz: setup-debian
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" POUR_FUZZ_N=1000000 \
		$(CARGO) test --locked -p pour-e2e --test fuzz -- --nocapture
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" POUR_SCHEMATHESIS="$$(scripts/setup-schemathesis.sh)" \
		POUR_SCHEMATHESIS_EXAMPLES=200 \
		$(CARGO) test --locked -p pour-e2e --test openapi_fuzz -- --nocapture

# The kill test at its full count: 100 SIGKILLs of a lone worker mid-pour
# (each robot halted by its deadman, each pour logged as aborted); then the
# soak at its full size, on release binaries: 100 simulated cells pouring for
# 10 minutes beside 10^5 invented cell ids; and the bad-token flood for 60 s.
soak: setup-debian
	$(CARGO) build --locked -p pour-edge -p pour-inference
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" POUR_KILLS=100 \
		$(CARGO) test --locked -p pour-e2e --test kills -- --nocapture
	$(CARGO) build --locked --release -p pour-edge -p pour-inference
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" POUR_SOAK_CELLS=100 POUR_SOAK_S=600 POUR_SOAK_IDS=100000 \
		$(CARGO) test --locked --release -p pour-e2e --test soak -- --nocapture
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" POUR_FLOOD_S=60 \
		$(CARGO) test --locked -p pour-web --test api flood -- --nocapture

lint: setup-debian
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings

# The benchmark tables of docs/benchmarks.md (the capacity bench at 100, 500,
# 1000 and 2000 cells, its defaults; scripts/cost-curve.sh writes its curve).
bench: setup-debian
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" $(CARGO) bench --workspace --locked

# The paper's Fig. 7 from the committed models (docs/results/fig7.md);
# scripts/train-models.sh retrains the models themselves (hours).
figures: setup-debian
	scripts/figures.sh

# The robot experiments of docs/results/experiments.md (release build).
experiments: setup-debian
	ORT_DYLIB_PATH="$$(scripts/setup.sh)" $(CARGO) run --release --locked -p pour-experiments --bin pour-experiments -- $(or $(ARGS),run)
