# The two commands a user needs: `make demo` (the main job) and `make test`.
# Every target depends on `setup`, which is idempotent and fast when warm.
SHELL := /bin/bash
.DEFAULT_GOAL := help
ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
RUN := source $(ROOT)/env.sh &&

.PHONY: help setup demo test fuzz stress bench clean

help:
	@echo "make setup   build .venv/, install/ and env.sh (idempotent)"
	@echo "make demo    run the main job"
	@echo "make test    run the test suite"
	@echo "make fuzz    wide random hypothesis searches (FUZZ_MINUTES, FUZZ_FACTOR)"
	@echo "make stress  the fault tests STRESS_RUNS times: crashes, hangs, lost transitions"
	@echo "make bench   run every benchmark (prints each figure beside its same-run baseline), then"
	@echo "             write docs/benchmarks.md and README.md's table from that run (BENCH_ARGS=--quick)"

setup:
	@bash $(ROOT)/scripts/setup.sh

DEMO_ARGS ?= --n 5 --policy lock:pretrained --episodes 20 --starts report --seed 0

demo: setup
	@$(RUN) python -m era_controller.loop $(DEMO_ARGS)

# The linter, then the suite once. Hypothesis runs its derandomised `ci`
# profile (tests/fuzzing.py), so a run cannot go red by chance. If pytest dies
# of a signal, the crash report (faulthandler, every thread) is printed; a
# failure is never retried. A run still going after ERA_TEST_TIMEOUT seconds
# (default 3000; a full run takes 3-6 minutes here) is a hang: SIGABRT makes
# faulthandler print every thread's stack into that report, and it fails.
# --foreground keeps pytest in the terminal's process group, so Ctrl-C reaches it.
test: setup
	@$(RUN) cd $(ROOT) && echo "make test: ruff check (ruff.toml)" && ruff check src tests benchmarks scripts && \
	  export PYTHONUNBUFFERED=1 ERA_CRASH_LOG=$$(mktemp /tmp/era-pytest-crash.XXXXXX) && \
	  timeout --foreground -s ABRT -k 30 $${ERA_TEST_TIMEOUT:-3000} python -m pytest -q $(PYTEST_ARGS); rc=$$?; \
	  if [ $$rc -eq 124 ] || [ $$rc -eq 137 ]; then echo "make test: pytest hung (no exit after $${ERA_TEST_TIMEOUT:-3000} s)" >&2; rc=124; fi; \
	  if [ $$rc -gt 128 ]; then echo "make test: pytest was killed by signal $$((rc - 128))" >&2; fi; \
	  if [ $$rc -eq 124 ] || [ $$rc -gt 128 ]; then echo "make test: crash report:" >&2; cat "$$ERA_CRASH_LOG" >&2; fi; \
	  rm -f "$$ERA_CRASH_LOG"; \
	  if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5): failing" >&2; fi; \
	  exit $$rc

FUZZ_MINUTES ?= 0
FUZZ_FACTOR ?= 20
fuzz: setup
	@$(RUN) cd $(ROOT) && python scripts/fuzz.py --minutes $(FUZZ_MINUTES) --factor $(FUZZ_FACTOR)

STRESS_RUNS ?= 20
stress: setup
	@$(RUN) cd $(ROOT) && python scripts/stress.py --runs $(STRESS_RUNS)

# benchmarks/run_all.py: its BENCHMARKS list, each with its arguments; a
# failing benchmark stops the run and nothing is written. BENCH_ARGS: --quick,
# --only NAME ... (writes nothing), --no-write (prints the tables instead).
BENCH_ARGS ?=
bench: setup
	@$(RUN) cd $(ROOT) && python benchmarks/run_all.py $(BENCH_ARGS)

clean:
	rm -rf $(ROOT)/build $(ROOT)/install $(ROOT)/log $(ROOT)/env.sh
