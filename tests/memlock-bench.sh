#!/usr/bin/env bash
# The price of locked memory (BENCHMARKS.md, "Locked memory"): the
# one-machine deployment (a site for crane 1, its router, plant-sim's
# emulated CAN crane over socketcand, the gateway, the controller) run
# twice, without and with --realtime-priority (SCHED_FIFO for the loop
# threads and mlockall for the process), reading each service's resident
# (VmRSS) and locked (VmLck) memory from /proc after SETTLE_S seconds, and
# the gateway's status through the router to show the loop running.
#
#   cargo build --release -p rtg-router -p rtg-plant-sim -p rtg-gateway -p rtg-controller
#   tests/memlock-bench.sh
set -euo pipefail
cd "$(dirname "$0")/.."
B=${B:-target/release}
SETTLE_S=${SETTLE_S:-5}
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
memory() { grep -E '^(VmRSS|VmLck):' "/proc/$1/status" | awk '{printf "%s %6d MiB  ", $1, $2/1024}'; }
for flags in "" "--realtime-priority 10"; do
  work=$(mktemp -d /tmp/rtg-memlock-bench.XXXXXX)
  "$B/rtg-router" make-site --dir "$work/site" --host 127.0.0.1 --listen-address 127.0.0.1 \
    --port "$(free_port)" --crane 1 >/dev/null
  "$B/rtg-router" run --config "$work/site/router.json5" 2>"$work/router.log" &
  router=$!
  bus=$(free_port)
  "$B/rtg-plant-sim" serve-can --scenario scenarios/paper-digital.toml \
    --can-config deploy/can/full-size.toml --listen "127.0.0.1:$bus" >"$work/plant.out" 2>"$work/plant.err" &
  plant=$!
  sleep 1
  # shellcheck disable=SC2086 # $flags is a list of words
  "$B/rtg-gateway" run --crane 1 --config deploy/can/full-size.toml --bus "socketcand://127.0.0.1:$bus/can0" \
    --zenoh-config "$work/site/gateway-1.json5" $flags >"$work/gateway.out" 2>"$work/gateway.err" &
  gateway=$!
  # shellcheck disable=SC2086
  "$B/rtg-controller" --config deploy/controller/full-size.toml \
    --zenoh-config "$work/site/controller-1.json5" $flags >"$work/controller.out" 2>"$work/controller.err" &
  controller=$!
  sleep "$SETTLE_S"
  echo "${flags:-without --realtime-priority}:"
  echo "  gateway:    $(memory $gateway)"
  echo "  controller: $(memory $controller)"
  echo "  $("$B/rtg-ctl" status --crane 1 --zenoh-config "$work/site/operator.json5" 2>&1 | head -1)"
  kill "$controller" "$gateway" "$plant" "$router" 2>/dev/null || true
  wait 2>/dev/null || true
  rm -rf "$work"
done
