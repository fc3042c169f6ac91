# Thin wrapper over CMake. `make demo` and `make test` are the two set-up commands of the README.
BUILD ?= build
JOBS  ?= $(shell nproc)
CMAKE_FLAGS ?= -DCMAKE_BUILD_TYPE=Release
PREFIX ?= /usr/local

.PHONY: all deps build test demo install clean full-size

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

clean:
	rm -rf $(BUILD)
