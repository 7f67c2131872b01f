#!/bin/bash
# The shipped systemd units on a real systemd: runs as a service of the
# guest's PID 1 (tests/vm/run.sh --systemd), installs the deployment as
# deploy/README.md says (a system user, the binaries in /usr/local/bin, the
# units in /etc/systemd/system, make-site into /etc/rtg/site, a crane's
# files in /etc/rtg/cranes/41), starts the units with systemctl against the
# simulated crane and restarts the router under the running loop. What it
# saw goes to OUT for the host to judge (tests/tests/units.rs).
#
#   units.sh OUT RTG_DEMO REPO
#
# The guest's root is the host's files, read-only: /etc, /usr/local and
# /var get a writable layer in memory first (overlayfs), as a machine's
# own disk would be. The binaries are the test's rtg-testbed (the lab's
# rtg-demo, installed as rtg-demo), which is every
# service in one (`rtg-demo router run` is `rtg-router run`): each
# /usr/local/bin/rtg-<service> execs it with the service's name, so the
# unit's main PID is the service itself (Type=notify, NotifyAccess=main).
set -euo pipefail
out=$1 demo=$2 repo=$3
crane=41
# and /tmp a tmpfs (the units' PrivateTmp and PrivateDevices are set up
# there).
# The host's /tmp stays visible under /run/host-tmp: this script's output
# directory, the repository and the binary may live there (a CI clone),
# and are bound back in place on the new /tmp.
modprobe overlay
mkdir -p /run/host-tmp
mount --rbind /tmp /run/host-tmp
# Private: systemd makes every mount shared, and the tmpfs about to cover
# /tmp would propagate onto this bind of it too.
mount --make-rprivate /run/host-tmp
mount -t tmpfs -o mode=1777 tmpfs /tmp
for p in "$repo" "$out" "$(dirname "$demo")"; do
  case "$p" in
    /tmp/*) if [ ! -e "$p" ]; then mkdir -p "$p"; mount --rbind "/run/host-tmp/${p#/tmp/}" "$p"; fi ;;
  esac
done
for d in /etc /usr/local /var; do
  mkdir -p "/run/layer$d/upper" "/run/layer$d/work"
  mount -t overlay overlay -o "lowerdir=$d,upperdir=/run/layer$d/upper,workdir=/run/layer$d/work" "$d"
done

# deploy/README.md, "2. Install".
useradd --system --no-create-home --shell /usr/sbin/nologin rtg
useradd --system --no-create-home --shell /usr/sbin/nologin --gid rtg rtg-router
install -m 0755 "$demo" /usr/local/bin/rtg-demo
for s in router gateway controller plant-sim ctl; do
  printf '#!/bin/sh\nexec /usr/local/bin/rtg-demo %s "$@"\n' "$s" > "/usr/local/bin/rtg-$s"
  chmod 0755 "/usr/local/bin/rtg-$s"
done
install -m 0644 "$repo"/deploy/systemd/*.service /etc/systemd/system/
rtg-router make-site --dir /etc/rtg/site --host 127.0.0.1 --listen-address 127.0.0.1 \
  --crane $crane --runtime-dir /run/rtg --operator alice
chown -R rtg-router /etc/rtg/site

# The crane's files, the simulated crane (section 6). The full-size crane
# at a tenth of its rates and with patient timeouts: under software
# emulation on one CPU the debug build cannot keep 10 ms with four services
# and the router beside it (tests/tests/kernel_can.rs has the same).
install -d -o rtg -g rtg /etc/rtg/cranes/$crane
sed -e "s/^crane = 1$/crane = $crane/" -e 's/^period_ms = .*/period_ms = 100.0/' \
  -e 's/^heartbeat_ms = .*/heartbeat_ms = 100/' -e 's/^node_heartbeat_ms = .*/node_heartbeat_ms = 100/' \
  -e 's/^node_loss_ms = .*/node_loss_ms = 3000/' -e 's/^drive_consumer_heartbeat_ms = .*/drive_consumer_heartbeat_ms = 3000/' \
  -e 's/^drive_rpdo_timeout_ms = .*/drive_rpdo_timeout_ms = 3000/' -e 's/^sdo_timeout_ms = .*/sdo_timeout_ms = 3000/' \
  -e 's/^bring_up_budget_ms = .*/bring_up_budget_ms = 4000/' \
  "$repo/deploy/can/full-size.toml" > /etc/rtg/cranes/$crane/can.toml
sed -e "s/^cranes = \[1\]$/cranes = [$crane]/" -e 's/^nominal_period_s = [0-9.]*/nominal_period_s = 0.1/' \
  "$repo/deploy/controller/full-size.toml" > /etc/rtg/cranes/$crane/controller.toml
sed -e 's/^duration_s = .*/duration_s = 3600.0/' "$repo/scenarios/paper-digital.toml" \
  > /etc/rtg/cranes/$crane/sim-scenario.toml
cat > /etc/rtg/cranes/$crane/gateway.env <<EOF
RTG_BUS=socketcand://127.0.0.1:29536/can0
RTG_GATEWAY_FLAGS=--candump /var/lib/rtg/$crane/can.log --record /var/lib/rtg/$crane/run.rtgrun
EOF
chown -R rtg:rtg /etc/rtg/cranes
# The one change to the units: their systemd watchdogs at 10 s, not 2 s
# (a guest under emulation stalls for a second or two, which the
# gateway's own heartbeat rule reports; a real IPC does not).
for u in rtg-gateway@ rtg-controller@ rtg-router; do
  mkdir -p "/etc/systemd/system/$u.service.d"
  printf '[Service]\nWatchdogSec=10s\n' > "/etc/systemd/system/$u.service.d/emulation.conf"
done

# Each phase's start, seconds since boot, for the host to read even when
# the VM is killed by its timeout (the test prints it).
phase() { echo "$(cut -d' ' -f1 /proc/uptime) $*" >> "$out/progress.txt"; }
phase installed
# The journal, taken early enough for a VM about to be killed by the
# host's timeout (720 s) to leave it: a hung phase is read there.
(sleep 560; phase "journal taken by the timer"; journalctl --no-pager -o short-monotonic \
  | tail -300 > "$out/journal-at-timer.txt" 2>&1) &
timer=$!

units="rtg-router.service rtg-plant-sim@$crane.service rtg-gateway@$crane.service rtg-controller@$crane.service"
alice=/etc/rtg/site/operator-alice.json5
# Each rtg-ctl bounded: one that hangs says so instead of eating the VM's
# whole timeout.
ctl() { timeout 60 rtg-ctl status --crane $crane --zenoh-config $alice 2>&1 || true; }
# Waits (up to $1 s) until the status names every service alive, the
# gateway running and both drives enabled; leaves the status in $status.
wait_running() {
  local until=$((SECONDS + $1))
  while [ $SECONDS -lt $until ]; do
    # A unit that gave up (its start limit) will not come up.
    if systemctl is-failed -q $units; then
      status="failed: $(systemctl is-failed $units | paste -sd' ')"
      return 1
    fi
    status=$(ctl)
    # rtg-ctl is a whole Zenoh session over TLS: seconds of emulated CPU.
    if grep -q "(Running)" <<<"$status" && grep -q "alive: controller, gateway, plant" <<<"$status" \
      && [ "$(grep -c OperationEnabled <<<"$status")" = 2 ]; then
      return 0
    fi
    sleep 3
  done
  return 1
}
# One line per unit, from one systemctl call (each call is a second or
# more of emulated CPU).
show() {
  systemctl show -p Id,MainPID,NRestarts,ActiveState,SubState,StatusText $units | awk -F= '
    function unit() { if (id != "") print id " pid=" pid " restarts=" n " state=" a "/" sub_ " status=" st; id = "" }
    { v = substr($0, length($1) + 2) }
    $1 == "Id" { id = v } $1 == "MainPID" { pid = v } $1 == "NRestarts" { n = v }
    $1 == "ActiveState" { a = v } $1 == "SubState" { sub_ = v } $1 == "StatusText" { st = v }
    /^$/ { unit() }
    END { unit() }'
}

collect() {
  for u in $units; do
    systemd-analyze security "$u" 2>/dev/null | tail -1 | sed "s/^/$u /" >> "$out/security.txt" || true
  done
  journalctl --no-pager -o short-monotonic -u rtg-router -u "rtg-gateway@$crane" \
    -u "rtg-controller@$crane" -u "rtg-plant-sim@$crane" > "$out/journal.txt" 2>&1 || true
  kill "$timer" 2>/dev/null || true
  phase collected
  echo done > "$out/done"
}

# Section 3: enable and start.
systemctl daemon-reload
phase start
systemctl start $units || echo "systemctl start: $?" >> "$out/failures.txt"
if ! wait_running 120; then
  echo "$status" > "$out/status-started.txt"
  show > "$out/units-started.txt"
  collect
  exit 0
fi
phase started
echo started > "$out/started"
echo "$status" > "$out/status-started.txt"
show > "$out/units-started.txt"
ls -la /run/rtg > "$out/runtime-dir.txt" 2>&1 || true
# Each unit's threads and their scheduling, as its sandbox let it set
# them (the real-time ones: class FF and their priority).
for u in $units; do
  pid=$(awk -v u="$u" '$1 == u { sub("pid=", "", $2); print $2 }' "$out/units-started.txt")
  ps -L -o tid=,cls=,rtprio=,comm= -p "$pid" | sed "s/^/$u /" >> "$out/threads.txt" || true
done
syncs_before=$(sed -n 's/.*), \([0-9]*\) SYNCs.*/\1/p' <<<"$status" | head -1)

# A router restart: the loop rides it out (nothing else restarted).
phase restart
date +%s%N > "$out/restart-ns"
systemctl restart rtg-router.service || echo "systemctl restart: $?" >> "$out/failures.txt"
sleep 2
if wait_running 120; then echo resumed > "$out/resumed"; fi
phase resumed
echo "$status" > "$out/status-resumed.txt"
show > "$out/units-resumed.txt"
echo "${syncs_before:-0}" > "$out/syncs-before-restart"
# Operator commands after the restart: Alice's, signed with the key
# beside her config, taken; her config without the key, refused.
timeout 60 rtg-ctl disable --crane $crane --timeout-s 30 --zenoh-config $alice > "$out/disable.txt" 2>&1 || true
timeout 60 rtg-ctl enable --crane $crane --timeout-s 30 --zenoh-config $alice > "$out/enable.txt" 2>&1 || true
cp $alice /tmp/unsigned.json5
timeout 60 rtg-ctl disable --crane $crane --timeout-s 30 --zenoh-config /tmp/unsigned.json5 > "$out/unsigned.txt" 2>&1 || true
phase operator-commands-done
# The services' user reads none of the site's secrets: each service got
# its own client config from systemd.
# (One runuser for all: each is seconds of emulated PAM.)
runuser -u rtg -- sh -c 'for f in "$@"; do
    if cat "/etc/rtg/site/$f" > /dev/null 2>&1; then echo "$f readable"; else echo "$f denied"; fi
  done' sh users.txt router.key gateway-$crane.json5 controller-$crane.json5 operator-alice.key \
  operators.toml ca.crt > "$out/as-rtg.txt"
# The loop ran on after them: let it run a little, then stop the gateway
# so that its record is whole.
sleep 5
phase stop
systemctl stop rtg-controller@$crane.service rtg-gateway@$crane.service || true
cp /var/lib/rtg/$crane/run.rtgrun /var/lib/rtg/$crane/can.log "$out/" 2>/dev/null || true
systemctl stop rtg-plant-sim@$crane.service rtg-router.service || true
phase stopped

collect
