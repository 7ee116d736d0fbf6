# The README's commands. Everything a fresh machine needs is set up from here.
CARGO ?= cargo

.PHONY: test lint
test:
	$(CARGO) test --workspace --locked

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets --locked -- -D warnings
