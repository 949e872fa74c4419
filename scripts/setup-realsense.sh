#!/usr/bin/env bash
# Makes librealsense 2.56 available to `cargo build --features realsense` on a machine without a
# librealsense package (Debian 12 has none), idempotently, into .local/librealsense/.
#
# The PyPI wheel pyrealsense2 2.56.5 links librealsense statically into its Python extension,
# which exports the whole rs2_* C API. We copy that module out, give it librealsense's soname,
# add the libpython it needs, and describe it to pkg-config, which realsense-sys asks.
#
# On the robot, install librealsense 2.56 normally instead (Intel's packages or a source build)
# and do not run this: realsense-sys then finds the system's realsense2.pc.
#
# Prints the PKG_CONFIG_PATH to use on its last line.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
DIR="$ROOT/.local/librealsense"
VERSION=2.56.5
WHEEL_VERSION=2.56.5.9235
say() { echo "[setup-realsense] $*" >&2; }

apt_install() {
  if [ "$(id -u)" != 0 ]; then
    say "missing Debian packages $*: run as root or install them: apt-get install $*"; exit 1
  fi
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

missing=()
command -v patchelf >/dev/null 2>&1 || missing+=(patchelf)
command -v pkg-config >/dev/null 2>&1 || missing+=(pkg-config)
ldconfig -p | grep -q 'libusb-1.0.so.0' || missing+=(libusb-1.0-0)
ldconfig -p | grep -q 'libpython3.11.so.1.0' || missing+=(libpython3.11)
if [ ${#missing[@]} -gt 0 ]; then
  say "installing ${missing[*]}"
  apt_install "${missing[@]}"
fi

LIB="$DIR/lib/librealsense2.so.$VERSION"
if [ ! -f "$LIB" ]; then
  say "fetching pyrealsense2==$WHEEL_VERSION from PyPI (~11 MB) for its librealsense"
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  python3 -m pip download -q --no-deps --only-binary=:all: "pyrealsense2==$WHEEL_VERSION" -d "$tmp"
  mkdir -p "$DIR/lib/pkgconfig"
  python3 - "$tmp" "$LIB.part" <<'PY'
import glob, sys, zipfile
whl = glob.glob(sys.argv[1] + "/pyrealsense2-*.whl")[0]
with zipfile.ZipFile(whl) as z:
    names = [n for n in z.namelist() if n.startswith("pyrealsense2/pyrealsense2.cpython-")]
    if not names:
        sys.exit("the wheel has no pyrealsense2 extension module")
    with z.open(names[0]) as f, open(sys.argv[2], "wb") as o:
        o.write(f.read())
PY
  patchelf --set-soname librealsense2.so.2.56 "$LIB.part"
  patchelf --add-needed libpython3.11.so.1.0 "$LIB.part"
  mv "$LIB.part" "$LIB"
fi
ln -sf "librealsense2.so.$VERSION" "$DIR/lib/librealsense2.so.2.56"
ln -sf "librealsense2.so.2.56" "$DIR/lib/librealsense2.so"
mkdir -p "$DIR/lib/pkgconfig"
cat > "$DIR/lib/pkgconfig/realsense2.pc" <<EOF
prefix=$DIR
libdir=\${prefix}/lib
includedir=\${prefix}/include

Name: realsense2
Description: librealsense $VERSION (extracted from the pyrealsense2 wheel by scripts/setup-realsense.sh)
Version: $VERSION
Libs: -L\${libdir} -lrealsense2
Cflags:
EOF
say "librealsense: $LIB"
echo "$DIR/lib/pkgconfig"
