# Thin wrapper over CMake. `make demo` and `make test` are the two set-up commands of the README.
BUILD ?= build
JOBS  ?= $(shell nproc)
CMAKE_FLAGS ?= -DCMAKE_BUILD_TYPE=Release
PREFIX ?= /usr/local

.PHONY: all deps build test demo install clean full-size fuzz test-sanitize soak bench-compare

all: build

deps:
	@bash scripts/install-deps.sh

build: deps
	cmake -S . -B $(BUILD) $(CMAKE_FLAGS)
	cmake --build $(BUILD) -j $(JOBS)

test: build
	cd $(BUILD) && ctest --output-on-failure -j $(JOBS)

# The header, libthinkproprio.so / .a, the CLI, the CMake package and thinkproprio.pc under PREFIX.
install: build
	cmake --install $(BUILD) --prefix $(PREFIX)

demo: build
	@bash scripts/demo.sh $(BUILD)

# Full-size (~0.95 B parameters) synth / convert / run with timings and peak RSS; slow, not part of `make test`.
full-size: build
	@bash scripts/full_size.sh $(BUILD)

# thinkproprio f32 / bf16 / q8_0 / q4_0 against PyTorch fp32 / bf16 and ONNX Runtime on the full-size model, same
# inputs and threads, plus each format's accuracy against f32 (scripts/bench_compare.py; docs/bench-compare.md;
# README "Benchmark: make bench-compare"). Slow (minutes; the first run also converts and exports); not in `make test`.
# BENCH_ARGS passes options, e.g. BENCH_ARGS="--threads 1 --steps 9".
bench-compare: build
	python3 scripts/bench_compare.py --build $(BUILD) $(BENCH_ARGS)

# libFuzzer targets (clang, ASan + UBSan) in build-fuzz/, FUZZ_SECONDS each (fuzz/README.md); not part of make test.
FUZZ_SECONDS ?= 60
fuzz: deps
	@FUZZ_SECONDS=$(FUZZ_SECONDS) JOBS=$(JOBS) bash fuzz/run.sh

# The whole suite under ASan + UBSan + LeakSanitizer in build-sanitize/ (README, "Reliability"); not in make test.
test-sanitize: deps
	@JOBS=$(JOBS) bash scripts/test_sanitize.sh

# SOAK_N predicts (default 10000) through the C API on the tiny model, RSS at start and end (tests/soak/soak.c).
SOAK_N ?= 10000
soak: build
	@bash scripts/soak.sh $(BUILD) $(SOAK_N)

clean:
	rm -rf $(BUILD)
