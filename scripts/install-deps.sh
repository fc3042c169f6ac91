#!/usr/bin/env bash
# Installs, with apt-get, only the Debian 12 packages that are missing. Idempotent: a second run
# finds everything present and does nothing. Called by `make demo` and `make test`.
set -euo pipefail

packages=(
  cmake g++ make pkg-config          # build
  libeigen3-dev                      # Eigen: the tests' independent double-precision checks (kernels_test, selector_test)
  libopencv-dev                      # image decode / resize / overlays
  libsundials-dev                    # CVODE / ARKODE samplers for comparison
  libccd-dev                         # collision checks of predicted paths
  nlohmann-json3-dev                 # JSON: configs, safetensors headers, --json output
  libcli11-dev                       # command-line parsing
  libgtest-dev                       # unit tests
  nodejs npm                         # independent GGUF reader used by two tests
  python3-torch                      # torch.save byte-identity and bench --reference tests (torch 1.13, /usr/bin/python3)
  time                               # GNU time: wall time and peak RSS in `make full-size`
  python3 python3-numpy              # the Python module's tests (python/thinkproprio, tests/python); scripts/bench_compare.py
  libboost-dev libmsgpack-cxx-dev    # `thinkproprio serve`: Boost.Beast / Asio websocket + HTTP, msgpack codec
  python3-websockets python3-msgpack # the openpi-protocol test client (tests/serve)
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    # node/npm may come from outside Debian (e.g. a preinstalled Node.js): accept a working binary.
    if [ "$p" = nodejs ] && command -v node >/dev/null 2>&1; then continue; fi
    if [ "$p" = npm ] && command -v npm >/dev/null 2>&1; then continue; fi
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "install-deps: need root (or sudo) to apt-get install: ${missing[*]}" >&2; exit 1; fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
