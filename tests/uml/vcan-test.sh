#!/usr/bin/env bash
# The motor driver's CAN layer against the simulated wheel drives over real kernel SocketCAN:
# boots User-Mode Linux (the build machines' kernel has no CAN), brings up vcan0, runs
# qolo-can-exercise (the Driver core on SocketCAN) and qolo-can-drives (the sim's drives),
# then checks the exchange on the host with check.py. DESIGN.md section 9 has the recipe.
# Then the CANopen conformance phases (conformance-phases.sh, checked by check_conformance.py):
# qolo-can-exercise against drives emulated with the canopen package (canopen_drives.py), and
# qolo-can-drives against canopen's master (canopen_master.py): code this project did not write
# checking CiA 301/402 on both sides. conformance_selftest.py tests those scripts on the host.
# The phases are run by guest-phases.sh; guesttick measures the guest's own stalls meanwhile.
# One rule (stalls.py): a phase whose precondition was never reached, or that failed while the
# guest stalled longer than its bound, is "not measured: <why>" and is run once more, in a
# second boot (target/uml/run2); only a second such run fails, and it says "not measured".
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
gcc -O2 -o "$WORK/guesttick" tests/uml/guesttick.c
ALL="cia402 busoff jw conf-full conf-abort conf-sim"
boot() {  # WORKDIR PHASE...: one guest, these phases; 0 if it finished
  local w=$1
  shift
  rm -rf "$w" && mkdir -p "$w"
  # The guest's init. No dot in its path: kmod reads module options from the kernel command
  # line. The legacy FP registers hold no AVX state: glibc in the guest must not use AVX.
  cat > "$w/guestinit" <<GUEST
#!/bin/sh
export PATH=/usr/sbin:/usr/bin:/sbin:/bin
export GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX,-AVX2,-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD,-AVX_Fast_Unaligned_Load,-EVEX,-FMA,-FMA4
export PYTHONDONTWRITEBYTECODE=1
W=$w
exec > \$W/guest.log 2>&1
mount -t proc proc /proc
mount -t sysfs sys /sys
M=/usr/lib/uml/modules/\$(uname -r)/kernel
for m in net/can/can.ko net/can/can-raw.ko net/can/can-bcm.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
  insmod \$M/\$m || echo "insmod \$m failed"
done
ip link add dev vcan0 type vcan && ip link set up vcan0 && echo vcan0 up
$WORK/guesttick \$W/guest-ticks.txt 5 &
G=\$!
/bin/bash $ROOT/tests/uml/guest-phases.sh \$W $BIN $PY $T $*
kill \$G
echo done > \$W/guest.done
halt -f
GUEST
  chmod +x "$w/guestinit"
  local start=$SECONDS
  "$WORK/noxstate" linux.uml mem=512M rootfstype=hostfs rw init="$w/guestinit" con=null con0=fd:0,fd:1 \
    < /dev/null > "$w/uml.log" 2>&1 || true
  echo "vcan-test: guest ran $((SECONDS - start)) s ($*)"
  if [[ ! -f $w/guest.done ]]; then
    echo "vcan-test: the guest did not finish; its log:" >&2
    tail -n 20 "$w/guest.log" "$w/uml.log" >&2 || true
    return 1
  fi
}
judge() {  # WORKDIR PHASE...: the checks of these phases; prints "PHASE VERDICT" lines to WORKDIR/verdicts
  local w=$1 rc=0
  shift
  local vc=() cc=()
  for p in "$@"; do case $p in conf-*) cc+=("$p") ;; *) vc+=("$p") ;; esac; done
  ((${#vc[@]})) && { python3 tests/uml/check.py "$w" "$T" "${vc[@]}" || true; }
  ((${#cc[@]})) && { python3 tests/uml/check_conformance.py "$w" "$T" "${cc[@]}" || true; }
  python3 - "$w" "$@" > "$w/verdicts" <<'PY'
import json, sys
from pathlib import Path
w = Path(sys.argv[1])
v = {}
for f in ("verdicts-check.json", "verdicts-conformance.json"):
    if (w / f).exists():
        v.update(json.loads((w / f).read_text()))
for p in sys.argv[2:]:
    d = v.get(p, {"verdict": "violated", "why": "no verdict: its checker did not run to the end"})
    print(p, d["verdict"].replace(" ", "_"), d["why"])
PY
}
# One boot with every phase; the phases not measured are booted once more.
rc=0
boot "$WORK/run1" $ALL || exit 1
judge "$WORK/run1" $ALL
again=$(awk '$2 == "not_measured" {print $1}' "$WORK/run1/verdicts" | tr '\n' ' ')
final=$WORK/run1/verdicts
if [[ -n $again ]]; then
  echo "vcan-test: not measured, run once more: $again"
  awk '$2 == "not_measured" {print "  " $0}' "$WORK/run1/verdicts"
  # shellcheck disable=SC2086
  if boot "$WORK/run2" $again; then
    # shellcheck disable=SC2086
    judge "$WORK/run2" $again
    final=$WORK/final-verdicts
    awk '$2 != "not_measured"' "$WORK/run1/verdicts" > "$final"
    cat "$WORK/run2/verdicts" >> "$final"
  else
    exit 1
  fi
fi
echo "vcan-test: verdicts${again:+ (rerun: $again)}:"
while read -r phase verdict why; do
  case $verdict in
    passed) echo "  $phase: passed" ;;
    not_measured) echo "  $phase: FAILED, not measured twice: $why"; rc=1 ;;
    *) echo "  $phase: FAILED, violated: $why"; rc=1 ;;
  esac
done < "$final"
((rc == 0)) && echo "vcan-test: all phases passed" || echo "vcan-test: FAILED" >&2
exit $rc
