#!/usr/bin/env bash
# Install the PACNav onboard service on a companion computer, from a checkout of this repository:
#
#   sudo deploy/install.sh --uav uav1            # venv + package + unit + /etc/pacnav/uav1.toml
#   sudo systemctl enable --now pacnav-onboard@uav1
#
# Re-running upgrades the package in place and never overwrites an existing drone config.
# Environment overrides (for staging or unusual layouts):
#   PYTHON=python3            interpreter for the venv (>= 3.11)
#   PREFIX=/opt/pacnav        the venv goes to $PREFIX/venv
#   CONF_DIR=/etc/pacnav      one TOML file per drone: $CONF_DIR/<uav>.toml
#   UNIT_DIR=/etc/systemd/system
#   VENV_ARGS=                e.g. --system-site-packages to reuse apt's numpy/scipy on small boards
#   PIP_ARGS=                 extra pip arguments, e.g. --no-index --find-links /media/usb/wheels offline
#   SYSTEMCTL=systemctl       set to ':' to skip daemon-reload (no systemd running, staging)
set -euo pipefail

PYTHON=${PYTHON:-python3}
PREFIX=${PREFIX:-/opt/pacnav}
CONF_DIR=${CONF_DIR:-/etc/pacnav}
UNIT_DIR=${UNIT_DIR:-/etc/systemd/system}
VENV_ARGS=${VENV_ARGS:-}
PIP_ARGS=${PIP_ARGS:-}
SYSTEMCTL=${SYSTEMCTL:-systemctl}
SRC=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV=$PREFIX/venv
UAVS=()

usage() { sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }
die() { echo "install.sh: $*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case $1 in
        --uav) [ $# -ge 2 ] || die "--uav needs a name"; UAVS+=("$2"); shift 2 ;;
        -h|--help) usage 0 ;;
        *) echo "install.sh: unknown argument $1" >&2; usage 1 ;;
    esac
done
for uav in "${UAVS[@]}"; do
    [[ $uav =~ ^[A-Za-z0-9_-]+$ ]] || die "drone name '$uav': letters, digits, '_' and '-' only (it is a Zenoh key and a unit instance)"
done

"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || die "$PYTHON is older than 3.11"

echo "== virtual environment $VENV"
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv $VENV_ARGS "$VENV"
# shellcheck disable=SC2086  # PIP_ARGS is a list of arguments
"$VENV/bin/python" -m pip install --quiet --upgrade $PIP_ARGS "$SRC"
# ProtectSystem=strict makes the venv read-only at run time: compile now, not on every start
"$VENV/bin/python" -m compileall -q "$VENV/lib" >/dev/null || true
install -D -m 0644 "$SRC/README.md" "$PREFIX/share/doc/README.md"

echo "== drone configs in $CONF_DIR"
install -d -m 0755 "$CONF_DIR"
for uav in "${UAVS[@]}"; do
    conf=$CONF_DIR/$uav.toml
    if [ -e "$conf" ]; then
        echo "   $conf exists, kept"
    else
        "$VENV/bin/python" -m pacnav_onboard.config.settings | sed "s/^uav = \"uav1\"$/uav = \"$uav\"/" > "$conf.new"
        chmod 0644 "$conf.new"   # read by the service's dynamic user; holds no secrets
        mv "$conf.new" "$conf"
        echo "   wrote $conf (defaults; set [autopilot] connection and [zenoh] endpoints)"
    fi
    "$VENV/bin/pacnav-onboard" check-config "$conf" >/dev/null
done

echo "== systemd unit in $UNIT_DIR"
install -d -m 0755 "$UNIT_DIR"
sed -e "s|/opt/pacnav/|$PREFIX/|g" -e "s|/etc/pacnav/|$CONF_DIR/|g" \
    "$SRC/deploy/pacnav-onboard@.service" > "$UNIT_DIR/pacnav-onboard@.service.new"
chmod 0644 "$UNIT_DIR/pacnav-onboard@.service.new"
mv "$UNIT_DIR/pacnav-onboard@.service.new" "$UNIT_DIR/pacnav-onboard@.service"
"$SYSTEMCTL" daemon-reload

echo "== done. Next:"
for uav in "${UAVS[@]:-uav1}"; do
    echo "   systemctl enable --now pacnav-onboard@$uav    # journalctl -u pacnav-onboard@$uav -f"
done
