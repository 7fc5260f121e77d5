#!/usr/bin/env bash
# Capture against a real V4L2 driver: boots Debian's 6.1 kernel under qemu-system-x86_64 (KVM when
# /dev/kvm is usable, plain emulation otherwise) with the kernel's virtual capture driver vivid,
# runs ptzloc's checks inside (tests/vm/init.sh) and asserts their results here
# (tests/vm/assert.py). Everything comes from Debian packages: the kernel and busybox-static are
# downloaded (not installed) with apt-get and cached in ${XDG_CACHE_HOME:-~/.cache}/ptzloc/vm;
# qemu-system-x86 and cpio are installed when missing (sudo when not root).
#
#   tests/vm/run.sh                     # builds target/debug/ptzloc with --features v4l2 first
#   PTZLOC_VM_BIN=path/to/ptzloc tests/vm/run.sh   # uses that binary (built with --features v4l2)
#   PTZLOC_VM_KEEP=1 ...                # keeps the work folder (initramfs, console log)
#
# Exits 0 when every check passed, 1 when one failed, 2 when the VM could not be built or booted.
set -euo pipefail
cd "$(dirname "$0")/../.."
here=tests/vm
cache="${XDG_CACHE_HOME:-$HOME/.cache}/ptzloc/vm"
vm_timeout_s=${PTZLOC_VM_TIMEOUT_S:-420}
# A KVM guest reaches /init in ~2 s; one that has not in this long is taken as hung (nested
# virtualisation where /dev/kvm opens but the guest never runs: it used to wait out the 420 s).
kvm_boot_s=${PTZLOC_VM_KVM_BOOT_S:-30}
t_start=$SECONDS
say() { printf 'vm: %s\n' "$*" >&2; }
die() { say "error: $*"; exit 2; }

sudo_=""
[ "$(id -u)" -ne 0 ] && sudo_="sudo"
need=()
command -v qemu-system-x86_64 >/dev/null 2>&1 || need+=(qemu-system-x86)
command -v cpio >/dev/null 2>&1 || need+=(cpio)
apt_updated=0
apt_update() {
  [ "$apt_updated" = 1 ] && return 0
  $sudo_ apt-get update -qq
  apt_updated=1
}
if [ ${#need[@]} -gt 0 ]; then
  say "installing ${need[*]}"
  apt_update
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi

# ---- Debian packages: the newest 6.1 kernel apt knows, and busybox-static ----
newest_kernel() {
  apt-cache search --names-only '^linux-image-6\.1\.0-[0-9]+-amd64-unsigned$' 2>/dev/null |
    cut -d' ' -f1 | sort -V | tail -n 1
}
kpkg=${PTZLOC_VM_KERNEL_PKG:-$(newest_kernel)}
if [ -z "$kpkg" ]; then
  apt_update
  kpkg=$(newest_kernel)
fi
[ -n "$kpkg" ] || die "apt knows no linux-image-6.1.0-*-amd64-unsigned (a Debian 12 host is needed)"
mkdir -p "$cache/debs"
extract() { # package → folder under $cache with the package's files
  local pkg=$1 dir="$cache/$1"
  if [ ! -f "$dir/.done" ]; then
    if ! ls "$cache/debs/${pkg}"_*.deb >/dev/null 2>&1; then
      say "downloading $pkg"
      (cd "$cache/debs" && apt-get download -qq "$pkg" >&2 2>/dev/null) ||
        { apt_update >&2; (cd "$cache/debs" && apt-get download -qq "$pkg" >&2); }
    fi
    rm -rf "$dir"
    mkdir -p "$dir"
    dpkg-deb -x "$(ls "$cache/debs/${pkg}"_*.deb | sort -V | tail -n 1)" "$dir"
    touch "$dir/.done"
  fi
  echo "$dir"
}
kdir=$(extract "$kpkg")
# Debian moves to a new kernel ABI now and then: drop the cached older ones.
for old in "$cache"/linux-image-* "$cache"/debs/linux-image-*; do
  case "$(basename "$old")" in "$kpkg" | "${kpkg}"_*) ;; *) if [ -e "$old" ]; then rm -rf "$old"; fi ;; esac
done
bbdir=$(extract busybox-static)
vmlinuz=$(ls "$kdir"/boot/vmlinuz-* | head -n 1)
kver=$(basename "$vmlinuz" | sed 's/^vmlinuz-//')
moddir="$kdir/lib/modules/$kver/kernel"

# ---- the ptzloc binary ----
if [ -n "${PTZLOC_VM_BIN:-}" ]; then
  bin=$PTZLOC_VM_BIN
else
  say "cargo build --features v4l2"
  cargo build -q --features v4l2
  bin=target/debug/ptzloc
fi
[ -x "$bin" ] || die "$bin: no such executable"

# ---- the initramfs ----
work=$(mktemp -d "${TMPDIR:-/tmp}/ptzloc-vm.XXXXXX")
cleanup() {
  if [ -n "${PTZLOC_VM_KEEP:-}" ]; then say "kept $work"; else rm -rf "$work"; fi
}
trap cleanup EXIT
root="$work/root"
mkdir -p "$root"/{bin,dev,proc,sys,tmp,etc,lib/modules}
cp "$bbdir/bin/busybox" "$root/bin/busybox"
# The V4L2 stack vivid needs, in load order.
modules=(media/rc/rc-core media/cec/core/cec media/mc/mc media/v4l2-core/videodev
  media/common/videobuf2/videobuf2-common media/common/videobuf2/videobuf2-v4l2
  media/common/videobuf2/videobuf2-memops media/common/videobuf2/videobuf2-vmalloc
  media/common/videobuf2/videobuf2-dma-contig media/v4l2-core/v4l2-dv-timings
  media/common/v4l2-tpg/v4l2-tpg media/test-drivers/vivid/vivid)
: >"$root/etc/modules"
for m in "${modules[@]}"; do
  name=$(basename "$m")
  if [ -f "$moddir/drivers/$m.ko" ]; then
    cp "$moddir/drivers/$m.ko" "$root/lib/modules/$name.ko"
  elif [ -f "$moddir/drivers/$m.ko.xz" ]; then
    xz -dc "$moddir/drivers/$m.ko.xz" >"$root/lib/modules/$name.ko"
  else
    die "$kpkg has no $m.ko"
  fi
  echo "$name" >>"$root/etc/modules"
done
# The binary without its debug information, with the shared libraries and loader it names.
objcopy --strip-debug "$bin" "$root/bin/ptzloc"
# (A static binary has none: ldd fails and nothing is copied.)
{ ldd "$bin" 2>/dev/null || true; } | { grep -o '/[^ ]*' || true; } | sort -u | while read -r lib; do
  mkdir -p "$root$(dirname "$lib")"
  cp -L "$lib" "$root$lib"
done
cp "$here/init.sh" "$root/init"
cp "$here/ptzloc-vm.toml" "$root/etc/ptzloc-vm.toml"
# The CNN's model where the installed binary looks for it.
mkdir -p "$root/usr/share/ptzloc"
cp "$here/../../models/ellipse_cnn.onnx" "$root/usr/share/ptzloc/"
chmod +x "$root/init" "$root/bin/busybox"
(cd "$root" && find . | cpio -o -H newc --quiet) >"$work/initramfs.cpio"
say "initramfs $(du -m "$work/initramfs.cpio" | cut -f1) MiB ($kpkg, $(basename "$bin") $(du -m "$root/bin/ptzloc" | cut -f1) MiB)"

# ---- boot ----
console="$work/console.log"
qemu_args=(-m 1024 -smp 2 -nographic -no-reboot -nic none -monitor none -serial stdio
  -kernel "$vmlinuz" -initrd "$work/initramfs.cpio" -append "console=ttyS0 quiet loglevel=4 panic=-1")
boot() { # accel args… → qemu's exit status; the console in $console
  timeout "$vm_timeout_s" qemu-system-x86_64 "$@" "${qemu_args[@]}" </dev/null >"$console" 2>&1
}
# KVM when /dev/kvm works (PTZLOC_VM_ACCEL=tcg forces emulation); a /dev/kvm that is there but
# fails (nested virtualisation without the MSRs qemu wants) falls back to emulation.
accel=tcg
t_boot=$SECONDS
set +e
if [ "${PTZLOC_VM_ACCEL:-}" != tcg ] && [ -w /dev/kvm ]; then
  accel=kvm
  : >"$console"
  timeout "$vm_timeout_s" qemu-system-x86_64 -accel kvm -cpu host "${qemu_args[@]}" </dev/null >"$console" 2>&1 &
  qpid=$!
  waited=0
  while [ "$waited" -lt "$kvm_boot_s" ] && kill -0 "$qpid" 2>/dev/null &&
    ! grep -q '@@BOOTED' "$console"; do
    sleep 1
    waited=$((waited + 1))
  done
  # timeout(1) passes the TERM on to qemu, which then exits 0: the console says whether it booted.
  grep -q '@@BOOTED' "$console" || kill "$qpid" 2>/dev/null
  wait "$qpid"
  qrc=$?
  if ! grep -q '@@BOOTED' "$console"; then
    say "KVM failed ($(grep -m1 -i error "$console" || echo "exit $qrc, not booted after ${waited}s")); emulating instead"
    accel=tcg
    t_boot=$SECONDS
  fi
fi
if [ "$accel" = tcg ]; then
  boot -accel tcg
  qrc=$?
fi
set -e
t_vm=$((SECONDS - t_boot))
[ "$qrc" -eq 124 ] && say "the VM ran past ${vm_timeout_s}s and was stopped"
if [ -n "${PTZLOC_VM_CONSOLE:-}" ]; then cp "$console" "$PTZLOC_VM_CONSOLE"; fi
set +e
python3 "$here/assert.py" "$console" "$accel" "$t_vm" "$((t_boot - t_start))"
arc=$?
set -e
if [ "$arc" -ne 0 ]; then
  say "console log (last 80 lines):"
  tail -n 80 "$console" >&2
fi
exit "$arc"
