#!/usr/bin/env bash
# Checks a built package: its contents, an install into a scratch root (dpkg --root, maintainer
# scripts run with $DPKG_ROOT so the host is untouched), the installed binary (under qemu for
# arm64) validating the installed configuration, then removal and purge.
#
#   packaging/test-deb.sh target/deb/ptzloc_<ver>_arm64.deb
set -euo pipefail
deb=$1
fail() { echo "test-deb: FAIL: $*" >&2; exit 1; }
contents=$(dpkg-deb --contents "$deb")
for f in ./usr/bin/ptzloc ./usr/share/ptzloc/ellipse_cnn.onnx ./lib/systemd/system/ptzloc.service \
         ./etc/ptzloc/ptzloc.toml ./lib/udev/rules.d/65-ptzloc.rules; do
  grep -q " $f\$" <<<"$contents" || fail "$f not in $deb"
done
arch=$(dpkg-deb --field "$deb" Architecture)
echo "test-deb: $deb ($arch, $(du -k "$deb" | cut -f1) KiB): $(grep -c '' <<<"$contents") entries"
echo "test-deb: depends: $(dpkg-deb --field "$deb" Depends); binary $(dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/bin/ptzloc | wc -c | awk '{printf "%.1f MiB", $1/1048576}') stripped"

root=$(mktemp -d)
trap 'rm -rf "$root" "$root.dpkg.log"' EXIT
mkdir -p "$root/var/lib/dpkg/updates" "$root/var/lib/dpkg/info"
touch "$root/var/lib/dpkg/status" "$root/var/lib/dpkg/available"
# The forced warnings (foreign architecture, libc6 not in the empty root) go to a log shown on failure.
dpkgr() {
  dpkg --root="$root" --log=/dev/null --force-architecture --force-depends \
       --force-script-chrootless --force-not-root "$@" 2>>"$root.dpkg.log" || { cat "$root.dpkg.log" >&2; return 1; }
}
dpkgr -i "$deb" >/dev/null
dpkgr -s ptzloc | grep -q '^Status: install ok installed' || fail "not installed"
[ -L "$root/etc/systemd/system/multi-user.target.wants/ptzloc.service" ] || fail "postinst did not enable the unit"
grep -q '^conffile\|/etc/ptzloc/ptzloc.toml' "$root/var/lib/dpkg/info/ptzloc.conffiles" || fail "config is not a conffile"

run=("$root/usr/bin/ptzloc")
if [ "$arch" = arm64 ] && [ "$(uname -m)" != aarch64 ]; then
  run=(qemu-aarch64 -L /usr/aarch64-linux-gnu "$root/usr/bin/ptzloc")
fi
"${run[@]}" check-config "$root/etc/ptzloc/ptzloc.toml" >/dev/null || fail "installed config does not validate"
PTZLOC_MODEL="$root/usr/share/ptzloc/ellipse_cnn.onnx" "${run[@]}" --version >/dev/null || fail "binary does not run"
echo "test-deb: installed into a scratch root; unit enabled; $("${run[@]}" --version) runs and accepts the installed configuration"

dpkgr -r ptzloc >/dev/null
[ ! -e "$root/etc/systemd/system/multi-user.target.wants/ptzloc.service" ] || fail "remove left the unit enabled"
[ -e "$root/etc/ptzloc/ptzloc.toml" ] || fail "remove must keep the conffile"
dpkgr -P ptzloc >/dev/null
[ ! -e "$root/etc/ptzloc/ptzloc.toml" ] || fail "purge must remove the conffile"
echo "test-deb: remove keeps the configuration, purge removes it: ok"
