#!/usr/bin/env bash
# Installs every Debian 12 package gonio needs to build, test and run. Safe to run twice:
# apt-get install is idempotent, and the update is skipped when the lists are fresh.
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git
  libmodbus-dev libserialport-dev libusb-1.0-0-dev libsqlite3-dev sqlite3
  libspdlog-dev libfmt-dev libceres-dev libeigen3-dev
  libtomlplusplus-dev libcli11-dev nlohmann-json3-dev libcpp-httplib-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  umockdev libumockdev-dev socat mbpoll
  python3 python3-pymodbus python3-serial-asyncio python3-numpy python3-scipy
  libsystemd-dev clang libclang-rt-14-dev
  libcairo2-dev
  libjs-dygraphs chromium chromium-driver python3-selenium
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#packages[@]} packages already installed"
  exit 0
fi

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "setup: installing ${#missing[@]} packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "setup: done"
