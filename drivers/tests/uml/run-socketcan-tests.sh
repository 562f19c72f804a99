#!/bin/sh
# Runs the drivers' SocketCAN tests (tests/socketcan.rs) against a real vcan0 inside
# User-Mode Linux (DESIGN.md §6), for kernels without CONFIG_CAN.
# Needs: apt-get install -y user-mode-linux busybox-static can-utils. Run as root.
# Exit status: the test binary's. The bus traffic is left in $OUT/candump.log, so it can be
# checked with `python3 -m cantools decode drivers/scarad.dbc < $OUT/candump.log`.
set -eu
cd "$(dirname "$0")/../.."
OUT=${OUT:-$(mktemp -d /tmp/scarad-uml.XXXXXX)}
# Build on the host; only the prebuilt binary runs inside UML.
BIN=$(cargo test -p scarad-drivers --test socketcan --no-run --message-format=json 2>/dev/null \
    | sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -n 1)
[ -x "$BIN" ] || { echo "cannot build the socketcan test binary" >&2; exit 2; }
cat > "$OUT/init.sh" <<INIT
#!/bin/sh
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
M=/usr/lib/uml/modules/\$(uname -r)/kernel
for m in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
    busybox insmod \$M/\$m
done
ip link add dev vcan0 type vcan && ip link set up vcan0
candump -L vcan0 > $OUT/candump.log 2>&1 &
sleep 0.2
cd $PWD
$BIN --test-threads=1 > $OUT/tests.log 2>&1
echo \$? > $OUT/rc
sleep 0.2
kill %1
poweroff -f
INIT
chmod +x "$OUT/init.sh"
rm -f "$OUT/rc"
linux.uml mem=1G root=/dev/root rootfstype=hostfs rootflags=/ rw init="$OUT/init.sh" \
    con=null con0=fd:0,fd:1 < /dev/null > "$OUT/console.log" 2>&1 || true
cat "$OUT/tests.log" 2>/dev/null || cat "$OUT/console.log"
if grep -q SKIPPED "$OUT/tests.log" 2>/dev/null; then
    echo "vcan0 was not created inside UML" >&2
    exit 1
fi
[ -f "$OUT/rc" ] || { echo "UML did not report a result (see $OUT/console.log)" >&2; exit 1; }
exit "$(cat "$OUT/rc")"
