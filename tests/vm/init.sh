#!/bin/busybox sh
# /init of the VM tests/vm/run.sh boots: loads the V4L2 stack and vivid, runs ptzloc's checks
# against /dev/video0 and prints each result on the serial console as one line
#   @@RESULT <name> rc=<exit status> <stdout of the check, one JSON object or text>
# (stderr of the checks as "@@LOG <name> <line>"), then powers off. tests/vm/assert.py reads them.
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
mount -t tmpfs tmp /tmp
ip link set lo up
uptime_s() { cut -d' ' -f1 /proc/uptime; }
echo "@@BOOTED $(uptime_s)"

for m in $(cat /etc/modules); do
  insmod "/lib/modules/$m.ko" || echo "@@RESULT insmod-$m rc=1"
done
i=0
while [ ! -e /dev/video0 ] && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
echo "@@RESULT video0 rc=$([ -e /dev/video0 ]; echo $?) $(cat /sys/class/video4linux/video0/name 2>/dev/null)"
t_checks=$(uptime_s)
echo "@@CHECKS-START $t_checks"

# report NAME RC OUT ERR: one result line and the check's stderr.
report() {
  echo "@@RESULT $1 rc=$2 $(tr '\n' ' ' <"$3")"
  sed "s/^/@@LOG $1 /" "$4"
}

# 1. Each format ptzloc supports that vivid offers: negotiate, stream, convert, measure the bars.
for f in YUYV UYVY NV12 RGB3; do
  /bin/ptzloc capture-check --device /dev/video0 --format $f --width 640 --height 480 \
    --frames 5 --json >/tmp/out 2>/tmp/err
  report "format-$f" $? /tmp/out /tmp/err
done

# 2. A stall (vivid drops every buffer): timeouts, no reopen, frames again.
/bin/ptzloc capture-check --device /dev/video0 --format YUYV --frames 3 --stall-test --json \
  >/tmp/out 2>/tmp/err
report stall $? /tmp/out /tmp/err

# 3. An unplug: vivid's Disconnect control, then the module reloaded (the device comes back).
#    rmmod succeeds only once ptzloc has closed its handle, i.e. after it noticed the loss.
/bin/ptzloc capture-check --device /dev/video0 --format YUYV --frames 3 --unplug-test \
  --reopen-timeout 40 --json >/tmp/out 2>/tmp/err &
pid=$!
i=0
while ! grep -q "pressed the driver's Disconnect" /tmp/err && [ $i -lt 200 ]; do
  sleep 0.1
  i=$((i + 1))
done
i=0
until rmmod vivid 2>/dev/null; do
  i=$((i + 1))
  [ $i -ge 200 ] && break
  sleep 0.1
done
echo "@@LOG unplug-host rmmod after $i tries at $(uptime_s)"
sleep 1
insmod /lib/modules/vivid.ko && echo "@@LOG unplug-host vivid loaded again at $(uptime_s)"
wait $pid
report unplug $? /tmp/out /tmp/err
i=0
while [ ! -e /dev/video0 ] && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done

# 4. The service: kind = "v4l2" on vivid, the PTZ an emulated VISCA camera on loopback.
/bin/ptzloc emulate-camera --protocol visca-udp --listen 127.0.0.1:52381 >/tmp/emu.out 2>&1 &
emu=$!
sleep 0.5
/bin/ptzloc run --config /etc/ptzloc-vm.toml >/tmp/run.out 2>/tmp/run.err &
svc=$!
i=0
# The CNN's model is optimised at start: slow under emulation (no KVM), so up to 2 minutes.
while ! grep -q "first frame processed" /tmp/run.err && [ $i -lt 1200 ] && kill -0 $svc 2>/dev/null; do
  sleep 0.1
  i=$((i + 1))
done
sleep 4
kill -TERM $svc
wait $svc
report run $? /tmp/run.out /tmp/run.err
kill $emu 2>/dev/null
wait $emu 2>/dev/null

t_end=$(uptime_s)
echo "@@CHECKS-END $t_end"
echo "@@DONE"
sync
poweroff -f
