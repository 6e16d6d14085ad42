#!/usr/bin/env bash
# Installs the Qolo control software as systemd services on this machine (the UP-Squared, or
# a bench with the simulated plant). Idempotent: run it again after an update. See
# deploy/README.md for the board preparation around it.
#
#   deploy/install.sh [--bin-dir DIR] [--config FILE] [--sim] [--start]
#   deploy/install.sh --uninstall [--purge]
set -euo pipefail
# paths given on the command line are the caller's, resolved before we move to the tree
abs() { [[ $1 == /* ]] && echo "$1" || echo "$PWD/$1"; }
cd_tree() { cd "$(dirname "$0")/.."; }
usage() {
  cat <<'EOF'
usage: deploy/install.sh [options]
  --bin-dir DIR   where the built binaries are (default: target/release)
  --config FILE   install FILE as /etc/qolo/qolo.toml (the old one is kept as .bak);
                  without it an existing /etc/qolo/qolo.toml is left alone
  --sim           enable qolo-sim.service (a bench without the hardware)
  --no-sim        disable it (without either, it stays as it was)
  --start         (re)start qolo.target when done
  --uninstall     stop and remove the services, binaries and unit files
  --purge         with --uninstall: also remove /etc/qolo and /var/lib/qolo
EOF
}
BIN_DIR= CONFIG= SIM= START=0 UNINSTALL=0 PURGE=0
while (($#)); do
  case $1 in
    --bin-dir) BIN_DIR=$(abs "${2:?--bin-dir needs a folder}"); shift 2 ;;
    --config) CONFIG=$(abs "${2:?--config needs a file}"); shift 2 ;;
    --sim) SIM=1; shift ;;
    --no-sim) SIM=0; shift ;;
    --start) START=1; shift ;;
    --uninstall) UNINSTALL=1; shift ;;
    --purge) PURGE=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
cd_tree
BIN_DIR=${BIN_DIR:-$PWD/target/release}
[[ $(id -u) == 0 ]] || { echo "install.sh: run as root (it creates a user and installs units)" >&2; exit 2; }
PROGRAMS=(qolo qolo-sim qolo-sensors qolo-intent qolo-safety qolo-motor qolo-logger)
UNITS=(qolo.target qolo-mesh.service qolo-sim.service qolo-logger.service qolo-sensors.service
       qolo-intent.service qolo-safety.service qolo-motor.service)
BIN=/usr/local/bin UNITDIR=/etc/systemd/system DOC=/usr/local/share/doc/qolo
have_systemd() { [[ -d /run/systemd/system ]]; }
say() { echo "install.sh: $*"; }

if ((UNINSTALL)); then
  if have_systemd; then
    systemctl disable --now qolo.target "${UNITS[@]}" 2>/dev/null || true
  fi
  for u in "${UNITS[@]}"; do rm -f "$UNITDIR/$u"; done
  rm -rf "$UNITDIR/qolo-.service.d" "$UNITDIR/qolo-mesh.service.d"
  # the command key of this boot
  rm -rf /run/qolo
  for p in "${PROGRAMS[@]}"; do rm -f "$BIN/$p"; done
  rm -f /etc/tmpfiles.d/qolo.conf /etc/udev/rules.d/60-qolo-sensors.rules \
        /etc/systemd/network/80-qolo-can0.network
  rm -rf "$DOC"
  if ((PURGE)); then rm -rf /etc/qolo /var/lib/qolo; say "config and logs removed"; fi
  have_systemd && systemctl daemon-reload
  say "uninstalled (the qolo user and group stay: userdel qolo to remove them)"
  exit 0
fi

for p in "${PROGRAMS[@]}"; do
  [[ -x $BIN_DIR/$p ]] || { echo "install.sh: $BIN_DIR/$p missing: cargo build --release first, or pass --bin-dir" >&2; exit 2; }
done
# the config the services will read must suit these binaries, new or kept
if [[ -n $CONFIG ]]; then
  "$BIN_DIR/qolo" check-config --config "$CONFIG" >/dev/null || exit 2
elif [[ -f /etc/qolo/qolo.toml ]]; then
  "$BIN_DIR/qolo" check-config --config /etc/qolo/qolo.toml >/dev/null \
    || { echo "install.sh: /etc/qolo/qolo.toml does not suit these binaries: fix it, or pass --config" >&2; exit 2; }
fi

# the user and group every service runs as, with no login and no home of its own
getent group qolo >/dev/null || { groupadd --system qolo; say "group qolo created"; }
if ! getent passwd qolo >/dev/null; then
  useradd --system --gid qolo --no-create-home --home-dir /var/lib/qolo \
          --shell /usr/sbin/nologin --comment "Qolo control software" qolo
  say "user qolo created"
fi

for p in "${PROGRAMS[@]}"; do install -m 0755 "$BIN_DIR/$p" "$BIN/$p"; done
install -d -m 0750 -o root -g qolo /etc/qolo
if [[ -n $CONFIG ]]; then
  [[ -f /etc/qolo/qolo.toml ]] && cp -p /etc/qolo/qolo.toml /etc/qolo/qolo.toml.bak
  install -m 0640 -o root -g qolo "$CONFIG" /etc/qolo/qolo.toml
  say "config $CONFIG installed as /etc/qolo/qolo.toml"
elif [[ ! -f /etc/qolo/qolo.toml ]]; then
  install -m 0640 -o root -g qolo deploy/config/qolo.toml /etc/qolo/qolo.toml
  say "default config installed as /etc/qolo/qolo.toml (sim backends: set backend = \"hardware\" per process)"
else
  say "/etc/qolo/qolo.toml kept"
fi
for u in "${UNITS[@]}"; do install -m 0644 "deploy/systemd/$u" "$UNITDIR/$u"; done
install -d -m 0755 "$UNITDIR/qolo-.service.d"
install -m 0644 deploy/systemd/qolo-.service.d/10-qolo.conf "$UNITDIR/qolo-.service.d/10-qolo.conf"
install -d -m 0755 "$UNITDIR/qolo-mesh.service.d"
install -m 0644 deploy/systemd/qolo-mesh.service.d/20-key.conf "$UNITDIR/qolo-mesh.service.d/20-key.conf"
install -m 0644 deploy/tmpfiles/qolo.conf /etc/tmpfiles.d/qolo.conf
install -d /etc/udev/rules.d /etc/systemd/network
install -m 0644 deploy/udev/60-qolo-sensors.rules /etc/udev/rules.d/60-qolo-sensors.rules
install -m 0644 deploy/networkd/80-qolo-can0.network /etc/systemd/network/80-qolo-can0.network
install -d "$DOC" && install -m 0644 deploy/README.md "$DOC/README.md"
say "binaries in $BIN, units in $UNITDIR"

if have_systemd; then
  systemd-tmpfiles --create /etc/tmpfiles.d/qolo.conf
  systemctl daemon-reload
  if command -v udevadm >/dev/null && [[ -S /run/udev/control ]]; then
    udevadm control --reload && udevadm trigger --subsystem-match=spidev --subsystem-match=gpio || true
  fi
  systemctl enable qolo.target >/dev/null
  case $SIM in
    1) systemctl enable qolo-sim.service >/dev/null; say "qolo-sim.service enabled (simulated plant)" ;;
    0) systemctl disable qolo-sim.service >/dev/null 2>&1 || true; say "qolo-sim.service disabled" ;;
    *) say "qolo-sim.service $(systemctl is-enabled qolo-sim.service 2>/dev/null || echo disabled), as it was" ;;
  esac
  say "qolo.target enabled: it starts at boot"
  if ((START)); then
    systemctl restart qolo.target
    say "qolo.target started: systemctl list-units 'qolo*' shows them"
  else
    say "start it now with: systemctl start qolo.target"
  fi
else
  say "systemd is not running here: files installed, nothing enabled"
fi
