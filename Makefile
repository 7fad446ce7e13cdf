# The two commands a newcomer needs: `make demo` and `make test`. Both install what they need.
# One cargo profile (release) and one feature set (`--workspace`, as `cargo test --workspace`
# resolves it) serve the demo, the tests and the benchmarks, so nothing is built twice.

CARGO ?= cargo
export CARGO_TERM_COLOR ?= never

.PHONY: demo test deps build lint bench clean

deps:
	@bash scripts/install-deps.sh

build: deps
	$(CARGO) build --release --workspace --bin edgetrace

## A simulated Mover6 cell traces the 600 mm aerostructure edge end to end; prints the result.
demo: build
	./target/release/edgetrace demo

## Every test: unit tests of each crate, the end-to-end tests over real processes, and the
## compose stack on the Docker engine (scripts/compose-test.sh).
test: deps
	@bash scripts/install-python-tools.sh >/dev/null
	@bash scripts/install-zenohd.sh >/dev/null
	@# A failed build is shown the disk and memory, then tried once more: a linker that ran
	@# short of either fails once, a real compile error fails twice.
	$(CARGO) test --release --workspace --no-run || { df -h . /tmp; free -m; $(CARGO) test --release --workspace --no-run; }
	$(CARGO) test --release --workspace
	bash scripts/api-fuzz.sh
	bash scripts/compose-test.sh

lint: deps
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --workspace --all-targets -- -D warnings

bench: deps
	$(CARGO) bench -p edgetrace-robot --bench ik
	$(CARGO) bench -p edgetrace-detect --bench detect

clean:
	$(CARGO) clean
	rm -rf out
