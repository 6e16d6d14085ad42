#!/usr/bin/env bash
# The units of deploy/systemd under a real systemd: boots a minimal Debian tree with systemd as
# PID 1 in systemd-nspawn (the build machines run no systemd), installs the project in it with
# deploy/install.sh (the sim backends, vm.toml), starts qolo.target and checks, in the guest:
# every unit active after READY, no watchdog restarts while healthy, `kill -9` of the motor
# and `kill -STOP` of the supervisor restarted by systemd (the second by its watchdog), the
# mesh back, the base never commanded meanwhile, a clean stop, install.sh idempotent and
# --uninstall. What the guest printed is in target/systemd/out/.
# One rule, as the vcan test's (tests/uml/stalls.py): the guest marks each phase of its checks,
# and guesttick (tests/uml/guesttick.c) measures its own stalls meanwhile; a phase whose checks
# failed while the guest stalled longer than its bound (1 s: the units' WatchdogSec, the
# tightest deadline the checks rely on), or whose precondition was never reached, is
# "not measured: <why>" and the whole boot is run once more; only a second such run fails, and
# it says "not measured", not that a rule was broken.
#
#   tests/systemd/nspawn-test.sh        (needs the workspace binaries built: debug)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT_DIR=$PWD
BIN=$(realpath "${QOLO_BIN_DIR:-$ROOT_DIR/target/debug}")
WORK=$ROOT_DIR/target/systemd
TREE=$WORK/root
OUT=$WORK/out
MIRROR=${MIRROR:-http://deb.debian.org/debian}
for b in qolo qolo-sim qolo-sensors qolo-intent qolo-safety qolo-motor qolo-logger; do
  [[ -x $BIN/$b ]] || { echo "nspawn-test: $BIN/$b missing: cargo build --workspace --bins first" >&2; exit 2; }
done
need=()
command -v debootstrap >/dev/null || need+=(debootstrap)
command -v systemd-nspawn >/dev/null || need+=(systemd-container)
if ((${#need[@]})); then
  echo "nspawn-test: installing ${need[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi
t0=$SECONDS
# The tree is made once per recipe and reused: in target/systemd, or, when .ci/run passes its
# cache (QOLO_CACHE_DIR, shared by the clones of one machine), there under the recipe's hash.
SUITE=bookworm
PACKAGES=systemd,systemd-sysv,dbus,procps
if [[ -n ${QOLO_CACHE_DIR:-} ]]; then
  recipe="$SUITE minbase $PACKAGES $MIRROR hostname=qolo-test journal=volatile"
  TREE=$QOLO_CACHE_DIR/nspawn-$(printf %s "$recipe" | sha256sum | cut -c1-16)
fi
if [[ ! -f $TREE/.tree-done ]]; then
  rm -rf "$TREE" && mkdir -p "$WORK" "$(dirname "$TREE")"
  echo "nspawn-test: debootstrap $SUITE into $TREE (about a minute)"
  debootstrap --variant=minbase --include=$PACKAGES \
    $SUITE "$TREE" "$MIRROR" > "$WORK/debootstrap.log" 2>&1 \
    || { tail -20 "$WORK/debootstrap.log" >&2; exit 1; }
  echo qolo-test > "$TREE/etc/hostname"
  # a volatile journal: each boot's starts empty
  mkdir -p "$TREE/etc/systemd/journald.conf.d"
  printf '[Journal]\nStorage=volatile\n' > "$TREE/etc/systemd/journald.conf.d/volatile.conf"
  touch "$TREE/.tree-done"
  echo "nspawn-test: tree made in $((SECONDS - t0)) s"
fi
# static: the tree's glibc may be older than the host's
mkdir -p "$WORK" && { gcc -O2 -static -o "$WORK/guesttick" tests/uml/guesttick.c 2>/dev/null \
  || gcc -O2 -o "$WORK/guesttick" tests/uml/guesttick.c; }
boot() {  # one boot of the tree with the checks; 0 if the guest finished them
rm -rf "$OUT" && mkdir -p "$OUT" "$TREE/out" "$TREE/work"
# Undo what an earlier run installed in the tree, so that this run installs afresh.
rm -rf "$TREE"/etc/systemd/system/qolo* "$TREE"/usr/local/bin/qolo* "$TREE"/etc/qolo "$TREE"/var/lib/qolo
rm -f "$TREE"/etc/systemd/system/multi-user.target.wants/qolo.target
rm -f "$TREE"/etc/systemd/system/multi-user.target.wants/guest-checks.service

cat > "$TREE/usr/local/sbin/guest-checks" <<GUEST
#!/bin/bash
# Runs in the guest, as a unit of its own, once the system is up.
exec > /out/result.log 2>&1
SRC=$ROOT_DIR
BIN=$BIN
TICK=$WORK/guesttick
GUEST
cat >> "$TREE/usr/local/sbin/guest-checks" <<'GUEST'
set -u
# each check is said with the phase it belongs to; the phases' times go to /out/marks.txt
PHASE=boot
phase() {
  echo "$PHASE end $(date +%s.%N)" >> /out/marks.txt
  PHASE=$1
  echo "$PHASE start $(date +%s.%N)" >> /out/marks.txt
}
ok() { echo "CHECK ok    [$PHASE] $*"; }
bad() { echo "CHECK FAIL  [$PHASE] $*"; FAILED=1; }
# a precondition never reached: the checks that need it say so and are not judged
unmeasured() { echo "CHECK not measured [$PHASE] $*"; }
FAILED=0
"$TICK" /out/guest-ticks.txt 20 &
echo "boot start $(date +%s.%N)" >> /out/marks.txt
CHAIN="qolo-mesh qolo-sim qolo-logger qolo-sensors qolo-intent qolo-safety qolo-motor"
pid() { systemctl show -p MainPID --value "$1.service"; }
# the main pid of a running unit, waiting up to 5 s for one being restarted; empty if none.
# Never 0: kill -STOP 0 would stop this script's own process group.
live_pid() {
  local p
  for _ in $(seq 1 50); do
    p=$(pid "$1")
    [[ -n $p && $p != 0 ]] && systemctl is-active -q "$1.service" && { echo "$p"; return 0; }
    sleep 0.1
  done
  return 1
}
restarts() { systemctl show -p NRestarts --value "$1.service"; }
all_active() { for u in $CHAIN; do systemctl is-active -q "$u.service" || return 1; done; }
wait_active() { for _ in $(seq 1 "$1"); do all_active && return 0; sleep 0.5; done; return 1; }
systemctl --version | head -1
systemctl is-system-running --wait
phase install
# 1. install, as deploy/README.md says, with the sim and the VM's timing budget
cd "$SRC"
deploy/install.sh --bin-dir "$BIN" --config deploy/config/vm.toml --sim --start && ok "install.sh" || bad "install.sh exit $?"
getent passwd qolo >/dev/null && ok "user qolo exists" || bad "no user qolo"
for u in qolo.target $CHAIN; do
  f=/etc/systemd/system/$u; [[ $u == *.target ]] || f=$f.service
  systemd-analyze verify "$f" > /out/verify-$u.txt 2>&1 && ok "systemd-analyze verify $u" \
    || { bad "systemd-analyze verify $u"; cat /out/verify-$u.txt; }
done
# 2. up: every unit active (Type=notify: active only after its READY)
phase up
UP=0
wait_active 60 && { ok "qolo.target: every unit active"; UP=1; } || bad "not all active: $(systemctl is-active $CHAIN | tr '\n' ' ')"
systemctl status 'qolo*' --no-pager -l > /out/status-up.txt 2>&1
for u in $CHAIN; do
  [[ $(systemctl show -p StatusErrno --value $u.service) == 0 ]] || bad "$u StatusErrno"
  [[ $(systemctl show -p WatchdogUSec --value $u.service) == 1s ]] || bad "$u watchdog $(systemctl show -p WatchdogUSec --value $u.service)"
  [[ $(systemctl show -p User --value $u.service) == qolo ]] || bad "$u not run as qolo"
done
[[ $(systemctl show -p PrivateNetwork --value qolo-motor.service) == no ]] && ok "the motor keeps the host's network (CAN)" || bad "the motor has a private network"
[[ $(systemctl show -p PrivateNetwork --value qolo-safety.service) == yes ]] && ok "the supervisor has a private network" || bad "the supervisor shares the host's network"
# the command key: the owner's folder is hidden from the other units, which get it from systemd
if nsenter -t "$(pid qolo-logger)" -m cat /run/qolo/credentials/qolo-command-key >/dev/null 2>&1; then
  bad "the logger can read the command key"
else ok "the logger cannot read the command key"; fi
nsenter -t "$(pid qolo-safety)" -m sh -c 'test -r /run/credentials/qolo-safety.service/qolo-command-key && ! cat /run/qolo/credentials/qolo-command-key' >/dev/null 2>&1 \
  && ok "the supervisor has its key from systemd, not the owner's folder" || bad "the supervisor's key"
# healthy loops kick their watchdogs: 5 s (five watchdog periods) without a restart
phase healthy
sleep 5
for u in $CHAIN; do [[ $(restarts $u) == 0 ]] || bad "$u restarted $(restarts $u) times while healthy"; done
all_active && ok "5 s healthy: no restarts, every watchdog fed" || bad "a unit fell over while healthy"
# what the supervisor commanded meanwhile: nobody leaned, so the base stays disarmed
# 3. kill -9 of the motor: systemd restarts it, nothing else goes down
phase kill-motor
((UP)) || unmeasured "the mesh never came up: nothing to kill"
# restarts counted from this phase's start: what an earlier phase did is its own verdict
declare -A r0; for u in $CHAIN; do r0[$u]=$(restarts $u); done
if p=$(live_pid qolo-motor); then
kill -9 "$p"; sleep 3
[[ $(pid qolo-motor) != "$p" && $(restarts qolo-motor) == $((r0[qolo-motor] + 1)) ]] && ok "motor killed (pid $p): restarted as pid $(pid qolo-motor)" || bad "motor not restarted: pid $(pid qolo-motor), restarts $(restarts qolo-motor) (${r0[qolo-motor]} before)"
for u in qolo-mesh qolo-sim qolo-sensors qolo-intent qolo-safety; do
  [[ $(restarts $u) == "${r0[$u]}" ]] || bad "$u restarted when the motor died"
done
else unmeasured "no motor running to kill (restarting)"; fi
# 4. kill -STOP of the supervisor: its loop stops kicking, the watchdog fires, it comes back
phase stop-supervisor
((UP)) || unmeasured "the mesh never came up: no supervisor to stop"
wd() { journalctl -b -u qolo-safety.service --no-pager | grep -c "Watchdog timeout"; }
w0=$(wd)
if p=$(live_pid qolo-safety); then
kill -STOP "$p"; sleep 4
(($(wd) > w0)) && ok "supervisor stopped (pid $p): watchdog timeout" || bad "no watchdog timeout for the stopped supervisor"
[[ $(pid qolo-safety) != "$p" ]] && ok "supervisor restarted as pid $(pid qolo-safety)" || bad "supervisor not restarted"
else unmeasured "no supervisor running to stop (restarting)"; fi
# 5. the mesh recovers: all active, and stays so
phase recover
wait_active 20 && sleep 3 && all_active && ok "mesh recovered: every unit active" || bad "mesh did not recover: $(systemctl is-active $CHAIN | tr '\n' ' ')"
systemctl status 'qolo*' --no-pager -l > /out/status-after.txt 2>&1
# 6. the base never moved: every drive command the logger recorded came from a disarmed
#    supervisor (the sim's user sits relaxed), seen in the supervisor's own journal
journalctl -b -u qolo-safety.service -o verbose --no-pager | grep -E '^ *(F_)?STATE=' | sort | uniq -c > /out/states.txt
grep -qE '(F_)?STATE=Inhibited' /out/states.txt || bad "no supervisor state in the journal: $(cat /out/states.txt)"
grep -qE 'STATE=(Arming|Armed|Stopping)' /out/states.txt && bad "the supervisor armed: $(cat /out/states.txt)" || ok "the supervisor stayed inhibited: $(tr -s ' \n' ' ' < /out/states.txt)"
# the realtime requests and what the kernel said to them, once per process
journalctl -b -u 'qolo*' --no-pager | grep -E "realtime:|scheduling:" > /out/realtime.txt || true
# logs: journald, per unit, no escape codes
journalctl -b -u 'qolo*' --no-pager -o short-monotonic > /out/journal.txt
grep -q $'\x1b\[' /out/journal.txt && bad "escape codes in the journal" || ok "journal without escape codes"
journalctl -b -u qolo-safety.service -o verbose --no-pager | grep -q "SYSLOG_IDENTIFIER=qolo-safety" && ok "journal records carry SYSLOG_IDENTIFIER=qolo-safety" || bad "no SYSLOG_IDENTIFIER"
# modes: what the services made is for the qolo user and group alone
find /dev/shm /tmp/iceoryx2 -name 'iox2_qolo_*' -perm /o=rwx > /out/open-to-others.txt
[[ ! -s /out/open-to-others.txt ]] && ok "no iceoryx2 file open to others" || bad "open to others: $(head -3 /out/open-to-others.txt)"
stat -c '%a %U:%G %n' /run/qolo/credentials /run/qolo/credentials/qolo-command-key /dev/shm/qolo_qolo* 2>&1 | tee /out/modes.txt
# 7. a clean stop of the whole target
phase stop
systemctl stop qolo.target; sleep 1
for u in $CHAIN; do systemctl is-active -q $u.service && bad "$u still active after stop"; done
ok "qolo.target stopped"
# 8. install.sh again changes nothing that runs; --uninstall removes it
phase reinstall
deploy/install.sh --bin-dir "$BIN" > /out/install-again.txt 2>&1 && ok "install.sh is idempotent" || bad "second install.sh failed"
[[ $(systemctl is-enabled qolo-sim.service) == enabled ]] && ok "a re-install without --sim keeps the plant enabled" || bad "the re-install disabled the plant"
deploy/install.sh --uninstall > /out/uninstall.txt 2>&1 && [[ ! -e /etc/systemd/system/qolo.target ]] && ok "install.sh --uninstall" || bad "--uninstall"
phase done
echo "FAILED=$FAILED"
echo TEST-DONE
sync
systemctl poweroff
GUEST
chmod +x "$TREE/usr/local/sbin/guest-checks"
# not named qolo-*: the services' drop-in (PartOf=qolo.target) must not apply to it
cat > "$TREE/etc/systemd/system/guest-checks.service" <<'EOF'
[Unit]
Description=the qolo systemd checks
After=multi-user.target
[Service]
Type=simple
ExecStart=/usr/local/sbin/guest-checks
[Install]
WantedBy=multi-user.target
EOF
ln -sf /etc/systemd/system/guest-checks.service "$TREE/etc/systemd/system/multi-user.target.wants/guest-checks.service"

tb=$SECONDS
# the binaries are seen in the guest where they are on the host (a QOLO_BIN_DIR outside the tree
# too: a cargo target dir of its own)
bin_bind=()
[[ $BIN == "$ROOT_DIR"/* ]] || bin_bind=(--bind-ro="$BIN")
# --register=no/--keep-unit: no machined or D-Bus on the host (its PID 1 is not systemd).
timeout 300 systemd-nspawn -q -b -D "$TREE" --register=no --keep-unit --console=pipe \
  --bind="$OUT":/out --bind-ro="$ROOT_DIR" "${bin_bind[@]}" < /dev/null > "$WORK/console.log" 2>&1 \
  || echo "nspawn-test: nspawn exit $?"
# left behind when the host's /run is no tmpfs
rm -rf /run/systemd/nspawn/propagate/"$(basename "$TREE")"
echo "nspawn-test: boot, checks and poweroff took $((SECONDS - tb)) s"
if ! grep -q '^TEST-DONE' "$OUT/result.log" 2>/dev/null; then
  echo "nspawn-test: the guest did not finish" >&2
  tail -n 40 "$WORK/console.log" "$OUT/result.log" >&2 || true
  return 1
fi
grep '^CHECK' "$OUT/result.log"
}

verdict() {  # prints the verdict of this boot's checks by the one rule; passed / violated / not measured
  python3 - "$OUT" <<'PY'
import re, sys
from pathlib import Path
sys.path.insert(0, "tests/uml")
from stalls import Guest, PASSED, VIOLATED, NOT_MEASURED
out = Path(sys.argv[1])
g = Guest(out)
bound_ms = 1000.0  # WatchdogSec: a stall longer than it trips systemd's watchdog rightly
failed, unmeasured = {}, {}
for line in (out / "result.log").read_text().splitlines():
    m = re.match(r"CHECK (FAIL|not measured) +\[([\w-]+)\] (.*)", line)
    if m:
        (failed if m[1] == "FAIL" else unmeasured).setdefault(m[2], []).append(m[3])
status, why = PASSED, []
if not g.ticking:
    print("nspawn-test: the guest's stalls are not known (guesttick did not run)", file=sys.stderr)
for ph in sorted(set(failed) | set(unmeasured)):
    st = g.phase_stall(ph)
    stalled = st is not None and st[0] > bound_ms
    if st is not None:
        print(f"nspawn-test: phase {ph}: the guest's longest stall {st[0]:.1f} ms (bound {bound_ms:g} ms)", file=sys.stderr)
    if ph in failed and not stalled and not unmeasured.get(ph):
        status = VIOLATED
        why.append(f"{ph}: " + "; ".join(failed[ph]))
    elif ph in failed:
        if status != VIOLATED:
            status = NOT_MEASURED
        reason = (f"the guest stalled {st[0]:.1f} ms during it, over its bound of {bound_ms:g} ms" if stalled
                  else "; ".join(unmeasured[ph]))
        why.append(f"{ph}: not measured: {reason} (failed: {'; '.join(failed[ph])})")
    else:
        if status == PASSED:
            status = NOT_MEASURED
        why.append(f"{ph}: not measured: " + "; ".join(unmeasured[ph]))
print(status.replace(" ", "_"), " | ".join(why))
PY
}

boot || exit 1
read -r v why < <(verdict)
if [[ $v == not_measured ]]; then
  echo "nspawn-test: not measured: $why"
  echo "nspawn-test: running it once more"
  rm -rf "$WORK/out.first-attempt" && mv "$OUT" "$WORK/out.first-attempt"
  boot || exit 1
  read -r v why < <(verdict)
fi
case $v in
  passed) echo "nspawn-test: all checks passed" ;;
  not_measured)
    echo "nspawn-test: FAILED, not measured twice: $why (the guest's output is in $OUT)" >&2
    exit 1 ;;
  *)
    echo "nspawn-test: FAILED, violated: $why (the guest's output is in $OUT)" >&2
    cat "$OUT/result.log" >&2
    exit 1 ;;
esac
