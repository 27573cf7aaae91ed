#!/usr/bin/env bash
# The onboard install on aarch64 Linux, emulated on an x86-64 Debian host: Debian bookworm's
# arm64 Python 3.11 (the Python of BlueOS and Raspberry Pi OS bookworm) under qemu-user, with
# the aarch64 wheels pip resolves for the onboard wheel, then `mapless check-policy` in it.
#
#   onboard/qemu-aarch64.sh [WORKDIR]        # default /tmp/mapless-aarch64; prints check-policy
#   WORKDIR/python -m mapless.cli ...         # afterwards: that interpreter, for anything else
#
# Needs apt-get and dpkg (the .debs are fetched with a private apt state under WORKDIR; the
# system's apt configuration is not changed) and network access to Debian and PyPI.
# QEMU 10 (Debian trixie's qemu-user, statically linked, so it runs on bookworm too) is used:
# bookworm's QEMU 7.2 shows the guest the host's x86 /proc/cpuinfo, and onnxruntime crashes at
# import (segmentation fault); QEMU 10 shows it an ARMv8 one.
set -euo pipefail
WORK=${1:-/tmp/mapless-aarch64}
REPO=$(cd "$(dirname "$0")/.." && pwd)
PY_HOST=${PY_HOST:-$REPO/.venv/bin/python}
mkdir -p "$WORK"
WORK=$(cd "$WORK" && pwd)

apt_fetch() {  # apt_fetch NAME ARCH SUITE PACKAGE...: .debs into $WORK/NAME/debs
  local name=$1 arch=$2 suite=$3; shift 3
  local d=$WORK/$name
  mkdir -p "$d/state/lists/partial" "$d/cache/archives/partial" "$d/debs"
  touch "$d/status"
  echo "deb http://deb.debian.org/debian $suite main" > "$d/sources.list"
  local opts=(-o "APT::Architecture=$arch" -o "APT::Architectures::=$arch" -o "Dir::State=$d/state"
              -o "Dir::State::status=$d/status" -o "Dir::Cache=$d/cache" -o "Dir::Etc::sourcelist=$d/sources.list"
              -o "Dir::Etc::sourceparts=/nonexistent")
  apt-get "${opts[@]}" -q update > /dev/null
  (cd "$d/debs" && apt-get "${opts[@]}" -q download "$@" > /dev/null 2>&1)
}

if [ ! -x "$WORK/qemu/usr/bin/qemu-aarch64" ]; then
  apt_fetch qemu-debs amd64 trixie qemu-user
  dpkg -x "$WORK"/qemu-debs/debs/qemu-user_*.deb "$WORK/qemu"
fi
if [ ! -x "$WORK/root/usr/bin/python3.11" ]; then
  apt_fetch arm64-debs arm64 bookworm python3.11-minimal libpython3.11-minimal libpython3.11-stdlib libc6 \
    libexpat1 zlib1g libssl3 libffi8 libbz2-1.0 liblzma5 libgcc-s1 libstdc++6 libuuid1 libcrypt1 libsqlite3-0 \
    libncursesw6 libtinfo6 libreadline8 libdb5.3 libnsl2 libtirpc3 libgssapi-krb5-2 libkrb5-3 libk5crypto3 \
    libcom-err2 libkrb5support0 libkeyutils1 media-types
  for deb in "$WORK"/arm64-debs/debs/*.deb; do dpkg -x "$deb" "$WORK/root"; done
fi

# the onboard wheel and its aarch64 dependencies (glibc 2.28 wheels at most: see
# tests/test_onboard_install.py for why the platforms are listed one by one)
rm -rf "$WORK/dist" "$WORK/site-packages"
"$PY_HOST" -m pip wheel -q --no-deps -w "$WORK/dist" "$REPO/onboard"
platforms=(--platform manylinux2014_aarch64)
for minor in $(seq 17 28); do platforms+=(--platform "manylinux_2_${minor}_aarch64"); done
"$PY_HOST" -m pip install -q --only-binary=:all: "${platforms[@]}" --python-version 3.11 --implementation cp \
  --target "$WORK/site-packages" "$WORK"/dist/mapless_onboard-*.whl

cat > "$WORK/python" <<EOF
#!/bin/sh
# aarch64 Python 3.11 (Debian bookworm) under qemu-user, with the onboard install
export PYTHONPATH="$WORK/site-packages"
exec "$WORK/qemu/usr/bin/qemu-aarch64" -L "$WORK/root" "$WORK/root/usr/bin/python3.11" "\$@"
EOF
chmod +x "$WORK/python"
cd /  # not the checkout: its mapless/ would shadow the installed one
"$WORK/python" -c "import platform, sys; print('python', sys.version.split()[0], platform.machine(), *platform.libc_ver())"
"$WORK/python" -m mapless.cli check-policy
