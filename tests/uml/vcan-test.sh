#!/usr/bin/env bash
# The motor driver's CAN layer against the simulated wheel drives over real kernel SocketCAN:
# boots User-Mode Linux (the build machines' kernel has no CAN), brings up vcan0, runs
# qolo-can-exercise (the Driver core on SocketCAN) and qolo-can-drives (the sim's drives),
# then checks the exchange on the host with check.py. DESIGN.md section 9 has the recipe.
# Then the CANopen conformance phases (conformance-phases.sh, checked by check_conformance.py):
# qolo-can-exercise against drives emulated with the canopen package (canopen_drives.py), and
# qolo-can-drives against canopen's master (canopen_master.py): code this project did not write
# checking CiA 301/402 on both sides. conformance_selftest.py tests those scripts on the host.
#
#   tests/uml/vcan-test.sh [--no-install]      (needs the workspace binaries built: debug,
#                                                and python3 with the canopen package)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
BIN=${QOLO_BIN_DIR:-$ROOT/target/debug}
WORK=$ROOT/target/uml
if [[ "${1:-}" != "--no-install" ]]; then
  missing=()
  command -v linux.uml >/dev/null || missing+=(user-mode-linux)
  command -v insmod >/dev/null || missing+=(kmod)
  command -v ip >/dev/null || missing+=(iproute2)
  command -v gcc >/dev/null || missing+=(gcc)
  if ((${#missing[@]})); then
    echo "vcan-test: installing ${missing[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
fi
for b in qolo-can-exercise qolo-can-drives; do
  [[ -x $BIN/$b ]] || { echo "vcan-test: $BIN/$b missing: run cargo build --workspace --bins first" >&2; exit 2; }
done
# The conformance phases run the canopen package (python-can under it) in the guest, with the
# host's interpreter itself: a pyenv shim does not run in the guest's bare environment.
PY=$(python3 -c 'import sys; print(sys.executable)')
"$PY" -c "import canopen, can" 2>/dev/null || { echo "vcan-test: $PY has no canopen: python3 -m pip install canopen" >&2; exit 2; }
rm -rf "$WORK" && mkdir -p "$WORK"
# The drives' timeouts (RPDO/SYNC silence, and the consumer heartbeat time the master writes
# into them). 50 ms on the device. In the guest the master itself goes unscheduled for up to
# 67 ms (its "late" events), and the drives see its heartbeats arrive up to 44 ms apart (their
# "heartbeat_gap" events, kernel stamps) although it sends one every 10 ms: at 50 ms, 2 of 5
# dev runs had a drive time out, rightly, after such a silence. So the test uses 150 ms;
# QOLO_UML_TIMEOUT_MS=50 runs the device's value.
T=${QOLO_UML_TIMEOUT_MS:-150}
# UML 6.1 fails on hosts with AMX ("ptrace set fp regs failed, errno = 14"): its XSTATE
# buffer is smaller than the host's. noxstate makes it fall back to the legacy FP registers.
gcc -O2 -o "$WORK/noxstate" tests/uml/noxstate.c
# The guest's init. No dot in its path: kmod reads module options from the kernel command
# line. The legacy FP registers hold no AVX state: glibc in the guest must not use AVX.
cat > "$WORK/guestinit" <<GUEST
#!/bin/sh
export PATH=/usr/sbin:/usr/bin:/sbin:/bin
export GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX,-AVX2,-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD,-AVX_Fast_Unaligned_Load,-EVEX,-FMA,-FMA4
export PYTHONDONTWRITEBYTECODE=1
W=$WORK
exec > \$W/guest.log 2>&1
mount -t proc proc /proc
mount -t sysfs sys /sys
M=/usr/lib/uml/modules/\$(uname -r)/kernel
for m in net/can/can.ko net/can/can-raw.ko net/can/can-bcm.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
  insmod \$M/\$m || echo "insmod \$m failed"
done
ip link add dev vcan0 type vcan && ip link set up vcan0 && echo vcan0 up
# 1. cia402: start-up, drive, quick stop, fault reset, then the master is killed.
$BIN/qolo-can-drives --timeout-ms $T --profile cia402 --duration-s 9.5 --out \$W/drives-cia402.jsonl --fault-trigger \$W/fault &
D=\$!
$BIN/qolo-can-exercise --consumer-ms $T --profile cia402 --plan full --out \$W/master-cia402.jsonl --fault-trigger \$W/fault &
X=\$!
sleep 8; kill -9 \$X; echo "master killed"
wait \$D
# 2. cia402: the interface goes down mid-run, and comes back.
$BIN/qolo-can-drives --timeout-ms $T --profile cia402 --duration-s 7 --out \$W/drives-busoff.jsonl &
D=\$!
$BIN/qolo-can-exercise --consumer-ms $T --profile cia402 --plan cruise --out \$W/master-busoff.jsonl &
X=\$!
sleep 3.5; ip link set vcan0 down; echo "vcan0 down"; sleep 1; ip link set vcan0 up; echo "vcan0 up"
sleep 2; kill -9 \$X
wait \$D
# 3. yamaha-jw: drive, then the master is killed.
$BIN/qolo-can-drives --timeout-ms $T --profile yamaha-jw --duration-s 5 --out \$W/drives-jw.jsonl &
D=\$!
$BIN/qolo-can-exercise --consumer-ms $T --profile yamaha-jw --plan cruise --out \$W/master-jw.jsonl &
X=\$!
sleep 3.5; kill -9 \$X; echo "master killed"
wait \$D
# 4-6. CANopen conformance with the canopen package (tests/uml/conformance-phases.sh).
/bin/bash $ROOT/tests/uml/conformance-phases.sh \$W $BIN $PY $T
echo done > \$W/guest.done
halt -f
GUEST
chmod +x "$WORK/guestinit"
start=$(date +%s)
"$WORK/noxstate" linux.uml mem=512M rootfstype=hostfs rw init="$WORK/guestinit" con=null con0=fd:0,fd:1 \
  < /dev/null > "$WORK/uml.log" 2>&1 || true
echo "vcan-test: guest ran $(( $(date +%s) - start )) s"
if [[ ! -f $WORK/guest.done ]]; then
  echo "vcan-test: the guest did not finish; its log:" >&2
  tail -20 "$WORK/guest.log" "$WORK/uml.log" >&2 || true
  exit 1
fi
rc=0
python3 tests/uml/check.py "$WORK" "$T" || rc=1
python3 tests/uml/check_conformance.py "$WORK" || rc=1
exit $rc
