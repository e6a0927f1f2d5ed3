#!/usr/bin/env bash
# The main job: installs what is needed, builds, and runs the demo on what exists so far.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo
cmake --build build --parallel "$(nproc)"
exec ./build/daemon/gonioctl/gonioctl report
