#!/bin/bash
# The CANopen conformance phases of vcan-test.sh, run inside the UML guest (vcan0 is up):
#   conformance-phases.sh WORKDIR BINDIR PYTHON CONSUMER_MS [full|abort|sim]...  (all three if none)
# 1, 2: qolo-can-exercise against two factory-default CiA 402 drives emulated with the
# canopen package (canopen_drives.py checks the CiA 301/402 rules on the master's side).
# 1: start-up, drive, quick stop, fault, then SIGTERM; 2: drive 2 refuses 0x6085 (abort
# 0x06090030). The master's exit status is kept, and "killed" if it outlived SIGTERM by 3 s.
# In 1 the SIGTERM waits, up to 10 s past its time, until both drives are enabled and moving
# (canopen_drives.py's --moving-file): what the SIGTERM checks need. A guest that stalls may
# still not get there; check_conformance.py then says "not measured".
# 3: Qolo's simulated drive (one node, no RPDO deadline: a factory drive) against canopen's
# master, BaseNode402 (canopen_master.py).
# (A separate bash script: dash, as the guest's init, dropped the first word of commands inside
# a shell function there.)
set -u
W=$1 BIN=$2 PY=$3 T=$4
shift 4
WHICH=${*:-full abort sim}
HERE=$(cd "$(dirname "$0")" && pwd)

conformance() {  # tag plan seconds wait-for-moving(0/1) drive-options...
  local tag=$1 plan=$2 secs=$3 moving=$4
  shift 4
  "$PY" "$HERE/canopen_drives.py" --iface vcan0 --out "$W/conf-drives-$tag.json" --ready-file "$W/conf-$tag.ready" \
    --term-file "$W/conf-$tag.term" --stop-file "$W/conf-$tag.stop" --moving-file "$W/conf-$tag.moving" --duration-s 50 "$@" &
  local drives=$!
  local i=0
  while [[ ! -f $W/conf-$tag.ready ]] && ((i < 300)); do sleep 0.1; i=$((i + 1)); done
  "$BIN/qolo-can-exercise" --consumer-ms "$T" --profile cia402 --plan "$plan" --out "$W/conf-master-$tag.jsonl" \
    --fault-trigger "$W/conf-$tag.fault" 2> "$W/conf-master-$tag.stderr" &
  local master=$!
  sleep "$secs"
  i=0
  while ((moving)) && [[ ! -f $W/conf-$tag.moving ]] && ((i < 100)); do sleep 0.1; i=$((i + 1)); done
  ((i)) && echo "conformance $tag: SIGTERM $((i / 10)).$((i % 10)) s late: waited for the drives to be enabled and moving"
  date +%s.%N > "$W/conf-$tag.term"
  kill -TERM "$master"
  echo "conformance $tag: SIGTERM to the master"
  # bash reaps the master itself: kill -0 fails once it has exited
  i=0
  while kill -0 "$master" 2>/dev/null && ((i < 30)); do sleep 0.1; i=$((i + 1)); done
  local killed=
  if kill -0 "$master" 2>/dev/null; then kill -9 "$master"; killed=killed; fi
  wait "$master"
  echo "$? $killed" > "$W/conf-master-$tag.exit"
  sleep 0.5
  touch "$W/conf-$tag.stop"
  wait "$drives"
}

for which in $WHICH; do
case $which in
full) conformance full full 8 1 --scenario full --fault-trigger "$W/conf-full.fault" ;;
abort) conformance abort cruise 6 0 --scenario abort --abort 0x6085:0 ;;
sim)

# Options the drive's --help does not list are left out (it is being rewritten).
H=$("$BIN/qolo-can-drives" --help 2>&1)
case "$H" in *--nodes*) DA="--nodes 1 --timeout-ms 0" ;; *) DA="--timeout-ms 600000" ;; esac
case "$H" in *--profile*) DA="$DA --profile cia402" ;; esac
case "$H" in *--duration-s*) DA="$DA --duration-s 60" ;; esac
case "$H" in *--out*) DA="$DA --out $W/conf-sim-drive.jsonl" ;; esac
# shellcheck disable=SC2086
"$BIN/qolo-can-drives" $DA &
D=$!
"$PY" "$HERE/canopen_master.py" --iface vcan0 --out "$W/conf-canopen-master.json" --drive-args "$DA"
kill "$D"
wait "$D"
;;
*) echo "conformance-phases: unknown phase $which" ;;
esac
done
