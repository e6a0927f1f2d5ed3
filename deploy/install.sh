#!/bin/sh
# Installs goniod and gonioctl as a systemd service on Debian 12 (docs/install.md).
# Idempotent: a second run keeps the existing rig file and token and only refreshes the binaries,
# the docs and the unit.
#
#   sudo deploy/install.sh [--build-dir DIR] [--prefix /usr/local] [--rig FILE] [--destdir ROOT]
#
# With DESTDIR (environment or --destdir) everything goes under ROOT and nothing touches the
# running system: no user is created, nothing is chowned to gonio, systemctl is not called.
set -eu

here=$(cd "$(dirname "$0")" && pwd)
source_dir=$(dirname "$here")
build_dir="$source_dir/build"
prefix=/usr/local
rig_file="$source_dir/rigs/single-interface.toml"
destdir=${DESTDIR:-}

usage() {
  sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'
}

while [ $# -gt 0 ]; do
  case "$1" in
    --build-dir) build_dir=${2:?--build-dir needs a directory}; shift 2 ;;
    --prefix) prefix=${2:?--prefix needs a directory}; shift 2 ;;
    --rig) rig_file=${2:?--rig needs a file}; shift 2 ;;
    --destdir) destdir=${2:?--destdir needs a directory}; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
  esac
done

case "$prefix" in
  /*) ;;
  *) echo "install.sh: --prefix must be an absolute path, got '$prefix'" >&2; exit 2 ;;
esac

goniod_bin="$build_dir/daemon/goniod/goniod"
gonioctl_bin="$build_dir/daemon/gonioctl/gonioctl"
for f in "$goniod_bin" "$gonioctl_bin"; do
  if [ ! -x "$f" ]; then
    echo "install.sh: $f is missing: build first (cmake -S . -B build -G Ninja && ninja -C build goniod gonioctl) or pass --build-dir" >&2
    exit 1
  fi
done
if [ ! -f "$rig_file" ]; then
  echo "install.sh: rig file $rig_file does not exist: pass --rig FILE" >&2
  exit 1
fi

if [ -z "$destdir" ] && [ "$(id -u)" -ne 0 ]; then
  echo "install.sh: run as root (sudo), or give --destdir ROOT to install into a staging tree" >&2
  exit 1
fi

bindir="$prefix/bin"
docdir="$prefix/share/doc/gonio"
unitdir=/etc/systemd/system
root=$destdir

# The service account: a system user without a login shell or home.
owner=""
if [ -z "$destdir" ]; then
  if ! getent group gonio >/dev/null; then groupadd --system gonio; fi
  if ! getent passwd gonio >/dev/null; then
    useradd --system --gid gonio --home-dir /var/lib/gonio --no-create-home \
      --shell /usr/sbin/nologin --comment "gonio daemon" gonio
  fi
  # Serial adapters and USB detectors; the groups exist on Debian by default.
  for g in dialout plugdev; do
    if getent group "$g" >/dev/null; then usermod -a -G "$g" gonio; fi
  done
  owner="gonio:gonio"
fi

install -d -m 755 "$root$bindir" "$root$docdir" "$root$unitdir"
install -m 755 "$goniod_bin" "$root$bindir/goniod"
install -m 755 "$gonioctl_bin" "$root$bindir/gonioctl"
for doc in "$source_dir"/docs/*.md; do
  [ -f "$doc" ] && install -m 644 "$doc" "$root$docdir/"
done

# /etc/gonio: readable by gonio only (the token lives there).
install -d -m 750 "$root/etc/gonio"
install -d -m 750 "$root/var/lib/gonio"
if [ -n "$owner" ]; then
  chown root:gonio "$root/etc/gonio"
  chown "$owner" "$root/var/lib/gonio"
fi

if [ -e "$root/etc/gonio/rig.toml" ]; then
  echo "install.sh: keeping the existing $root/etc/gonio/rig.toml"
else
  install -m 640 "$rig_file" "$root/etc/gonio/rig.toml"
  [ -n "$owner" ] && chown root:gonio "$root/etc/gonio/rig.toml"
  echo "install.sh: installed $root/etc/gonio/rig.toml from $rig_file: edit its endpoints for your rig"
fi

# The bearer token: created once, mode 600, owned by gonio (goniod refuses anything looser).
token="$root/etc/gonio/goniod.token"
if [ -s "$token" ]; then
  chmod 600 "$token"
  echo "install.sh: keeping the existing token $token"
else
  old_umask=$(umask)
  umask 077
  head -c 32 /dev/urandom | base64 | tr -d '/+=\n' > "$token.new"
  echo >> "$token.new"
  umask "$old_umask"
  chmod 600 "$token.new"
  mv "$token.new" "$token"
  echo "install.sh: created the token $token (mode 600)"
fi
[ -n "$owner" ] && chown "$owner" "$token"

# The unit, with this prefix's paths.
sed -e "s|@BINDIR@|$bindir|g" -e "s|@DOCDIR@|$docdir|g" "$here/goniod.service" > "$root$unitdir/goniod.service.new"
chmod 644 "$root$unitdir/goniod.service.new"
mv "$root$unitdir/goniod.service.new" "$root$unitdir/goniod.service"

if [ -z "$destdir" ] && command -v systemctl >/dev/null && [ -d /run/systemd/system ]; then
  systemctl daemon-reload
  echo "install.sh: installed goniod.service; start it with: systemctl enable --now goniod"
else
  echo "install.sh: installed $root$unitdir/goniod.service (systemctl not called)"
fi
