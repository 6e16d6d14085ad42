#!/bin/bash
# The phases of vcan-test.sh, run inside the UML guest (vcan0 is up, guesttick running):
#   guest-phases.sh WORKDIR BINDIR PYTHON CONSUMER_MS PHASE...
# PHASE: cia402 busoff jw (qolo-can-exercise against the sim's drives, checked by check.py),
# conf-full conf-abort conf-sim (conformance-phases.sh, checked by check_conformance.py).
# Each phase's start, end and moments of interest go to WORKDIR/marks.txt on the guest's
# CLOCK_REALTIME ("PHASE what SECONDS"): the checks compare them with the stalls guesttick saw.
set -u
W=$1 BIN=$2 PY=$3 T=$4
shift 4
HERE=$(cd "$(dirname "$0")" && pwd)
mark() { echo "$1 $2 $(date +%s.%N)" >> "$W/marks.txt"; }

for phase in "$@"; do
  mark "$phase" start
  case $phase in
    cia402)  # start-up, drive, quick stop, fault reset, then the master is killed
      "$BIN/qolo-can-drives" --timeout-ms "$T" --profile cia402 --duration-s 9.5 --out "$W/drives-cia402.jsonl" --fault-trigger "$W/fault" &
      D=$!
      "$BIN/qolo-can-exercise" --consumer-ms "$T" --profile cia402 --plan full --out "$W/master-cia402.jsonl" --fault-trigger "$W/fault" &
      X=$!
      sleep 8; kill -9 $X; mark "$phase" kill; echo "master killed"
      wait $D ;;
    busoff)  # the interface goes down mid-run, and comes back
      "$BIN/qolo-can-drives" --timeout-ms "$T" --profile cia402 --duration-s 7 --out "$W/drives-busoff.jsonl" &
      D=$!
      "$BIN/qolo-can-exercise" --consumer-ms "$T" --profile cia402 --plan cruise --out "$W/master-busoff.jsonl" &
      X=$!
      sleep 3.5; ip link set vcan0 down; mark "$phase" down; echo "vcan0 down"
      sleep 1; ip link set vcan0 up; mark "$phase" up; echo "vcan0 up"
      sleep 2; kill -9 $X
      wait $D ;;
    jw)  # yamaha-jw: drive, then the master is killed
      "$BIN/qolo-can-drives" --timeout-ms "$T" --profile yamaha-jw --duration-s 5 --out "$W/drives-jw.jsonl" &
      D=$!
      "$BIN/qolo-can-exercise" --consumer-ms "$T" --profile yamaha-jw --plan cruise --out "$W/master-jw.jsonl" &
      X=$!
      sleep 3.5; kill -9 $X; mark "$phase" kill; echo "master killed"
      wait $D ;;
    conf-*)
      /bin/bash "$HERE/conformance-phases.sh" "$W" "$BIN" "$PY" "$T" "${phase#conf-}" ;;
    *) echo "guest-phases: unknown phase $phase" ;;
  esac
  mark "$phase" end
done
