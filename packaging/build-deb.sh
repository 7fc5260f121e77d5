#!/usr/bin/env bash
# Builds the Debian package from a release build: the stripped binary, the model, the systemd unit,
# the default configuration (a conffile), udev rules and the maintainer scripts.
#
#   [PROFILE=dist] packaging/build-deb.sh [TARGET]   (default aarch64-unknown-linux-gnu → ptzloc_<ver>_arm64.deb)
#
# Expects target/TARGET/release/ptzloc (`cargo build --release --features v4l2 --target TARGET`;
# `.ci/aarch64.sh` builds it). Writes target/deb/ptzloc_<version>_<arch>.deb and prints its path.
set -euo pipefail
cd "$(dirname "$0")/.."
target=${1:-aarch64-unknown-linux-gnu}
case "$target" in
  aarch64-unknown-linux-gnu) arch=arm64; strip_=aarch64-linux-gnu-strip ;;
  x86_64-unknown-linux-gnu) arch=amd64; strip_=strip ;;
  *) echo "build-deb.sh: no Debian architecture known for $target" >&2; exit 2 ;;
esac
# Built on the board itself: the native strip.
[ "$arch" = arm64 ] && [ "$(uname -m)" = aarch64 ] && strip_=strip
# PROFILE=dist packs the fat-LTO build (`cargo build --profile dist …`, 20.5 MiB instead of 23.7).
profile=${PROFILE:-release}
bin="target/$target/$profile/ptzloc"
[ -x "$bin" ] || { echo "build-deb.sh: $bin missing: cargo build --profile $profile --features v4l2 --target $target" >&2; exit 66; }
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
root="$stage/ptzloc_${version}_$arch"
install -d "$root/DEBIAN" "$root/usr/bin" "$root/usr/share/ptzloc" "$root/lib/systemd/system" \
  "$root/etc/ptzloc" "$root/lib/udev/rules.d" "$root/usr/share/doc/ptzloc/board"
"$strip_" -o "$root/usr/bin/ptzloc" "$bin"
chmod 755 "$root/usr/bin/ptzloc"
install -m644 models/ellipse_cnn.onnx models/MODEL_CARD.md "$root/usr/share/ptzloc/"
install -m644 systemd/ptzloc.service "$root/lib/systemd/system/"
# The installed default is the commented default configuration (v4l2 capture, a Panasonic camera at
# 192.168.0.10, the trajectory log); /boot/firmware/ptzloc.toml, when present, is read first.
install -m644 src/config/default.toml "$root/etc/ptzloc/ptzloc.toml"
install -m644 packaging/deb/65-ptzloc.rules "$root/lib/udev/rules.d/"
install -m644 README.md systemd/README.md "$root/usr/share/doc/ptzloc/" 2>/dev/null || true
cp systemd/README.md "$root/usr/share/doc/ptzloc/systemd.md"
install -m644 board/*.toml board/*.md "$root/usr/share/doc/ptzloc/board/" 2>/dev/null || install -m644 board/*.toml "$root/usr/share/doc/ptzloc/board/"
install -m755 packaging/deb/postinst packaging/deb/prerm packaging/deb/postrm "$root/DEBIAN/"
echo /etc/ptzloc/ptzloc.toml > "$root/DEBIAN/conffiles"
# The newest glibc symbol version the binary needs sets the libc6 dependency.
glibc=$(readelf --version-info --wide "$root/usr/bin/ptzloc" | grep -o 'GLIBC_[0-9.]*' | sed 's/GLIBC_//' | sort -V | tail -1)
size_kib=$(du -sk --exclude=DEBIAN "$root" | cut -f1)
cat > "$root/DEBIAN/control" <<CONTROL
Package: ptzloc
Version: $version
Architecture: $arch
Maintainer: ptzloc developers <ptzloc@localhost>
Depends: libc6 (>= $glibc)
Recommends: systemd
Section: science
Priority: optional
Installed-Size: $size_kib
Homepage: https://example.invalid/ptzloc
Description: one ground PTZ camera as a 3D localisation system
 ptzloc captures a PTZ camera's video, finds a circular LED ring carried by a drone
 or robot with a small CNN, steers pan, tilt and zoom to keep it centred and large,
 turns the ring's apparent size into range, filters it with an adaptive particle
 filter and publishes the position (trajectory log, UDP JSON, MAVLink ODOMETRY,
 a status page). Runs as a sandboxed systemd service with a watchdog.
CONTROL
mkdir -p target/deb
out="target/deb/ptzloc_${version}_$arch.deb"
dpkg-deb --root-owner-group -Zxz --build "$root" "$out" >/dev/null
echo "$out"
