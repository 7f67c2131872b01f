#!/usr/bin/env bash
# The fleet benchmark (BENCHMARKS.md, "A fleet through one router"): N
# simulated cranes, each a plant-sim process on the wall clock at 100 Hz
# (ci-short, 6 s), one controller serving all N, every one a client of one
# TLS router with user/password and access control (a site made here), and
# optionally a monitor recording every crane. Prints per N the loop's round
# trip (state published -> its command received at the plant: the median of
# the cranes' p50, the worst crane's p99 and p99.9), missed deadlines and
# overruns over all samples, and the monitor's CPU time per crane beside
# that of `rtg-monitor count` (the same subscriptions through the same
# router, counting only), with its ratio: the monitor's cost over a
# subscriber's floor.
#
#   cargo build --release -p rtg-router -p rtg-plant-sim -p rtg-controller -p rtg-monitor
#   tests/fleet-bench.sh 1 10 20 30        # the Ns to run
#   PLANTS=one tests/fleet-bench.sh 10     # one plant-sim process for all N
#   COUNTER=0 tests/fleet-bench.sh 10      # without the counting subscriber
#
# Zenoh settings of the site (e.g. the router's queues) can be tried with
# ROUTER_JSON5=file: that file replaces the site's router.json5.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${B:-target/release}
SCENARIO=${SCENARIO:-scenarios/ci-short.toml}
work=$(mktemp -d /tmp/rtg-fleet-bench.XXXXXX)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$B/rtg-router" make-site --dir "$work/site" --host 127.0.0.1 --listen-address 127.0.0.1 --port "$port" >/dev/null
if [ -n "${ROUTER_JSON5:-}" ]; then cp "$ROUTER_JSON5" "$work/site/router.json5"; fi
"$B/rtg-router" run --config "$work/site/router.json5" 2>"$work/router.log" &
sleep 1
printf '%8s %10s %10s %12s %12s %10s %16s %16s %8s\n' cranes "p50/us" "p99/us" "p99.9/us" "missed/%" overruns "monitor ms/crane" "counter ms/crane" ratio
for n in "${@:-1 10}"; do
  dir="$work/n$n"; mkdir -p "$dir"
  cranes=$(seq 1001 $((1000 + n)))
  mon_pid=""
  if [ -x "$B/rtg-monitor" ]; then
    "$B/rtg-monitor" record --mcap-only --out "$dir/rec" --zenoh-config "$work/site/monitor.json5" \
      >"$dir/monitor.json" 2>"$dir/monitor.err" &
    mon_pid=$!
    count_pid=""
    if [ "${COUNTER:-1}" = 1 ]; then
      "$B/rtg-monitor" count --zenoh-config "$work/site/monitor.json5" \
        >"$dir/counter.json" 2>"$dir/counter.err" &
      count_pid=$!
    fi
    sleep 0.5
  fi
  args=(); for c in $cranes; do args+=(--crane "$c"); done
  if [ "${PLANTS:-}" = one ]; then
    "$B/rtg-plant-sim" serve --realtime "${args[@]}" --scenario "$SCENARIO" \
      --zenoh-config "$work/site/gateway.json5" >"$dir/plant-all.json" 2>"$dir/plant-all.err" &
  else
    for c in $cranes; do
      "$B/rtg-plant-sim" serve --realtime --crane "$c" --scenario "$SCENARIO" \
        --zenoh-config "$work/site/gateway.json5" >"$dir/plant-$c.json" 2>"$dir/plant-$c.err" &
    done
  fi
  "$B/rtg-controller" "${args[@]}" --config "$SCENARIO" --zenoh-config "$work/site/controller.json5" \
    --until-plants-leave >"$dir/controller.json" 2>"$dir/controller.err"
  mon_ms=""; count_ms=""
  cpu_ms() { # a process's CPU time per crane, ms; then stops it
    local ticks; ticks=$(awk '{print $14 + $15}' "/proc/$1/stat")
    kill -TERM "$1"; wait "$1" || true
    python3 -c "import os; print(f'{$ticks * 1000 / os.sysconf(\"SC_CLK_TCK\") / $n:.1f}')"
  }
  if [ -n "$mon_pid" ]; then
    mon_ms=$(cpu_ms "$mon_pid")
    if [ -n "$count_pid" ]; then count_ms=$(cpu_ms "$count_pid"); fi
  fi
  python3 - "$dir" "$n" "$mon_ms" "$count_ms" <<'PY'
import glob, json, statistics, sys
d, n, mon, count = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
s = [json.loads(l) for f in sorted(glob.glob(f"{d}/plant-*.json")) for l in open(f) if l.strip()]
assert len(s) == n, f"{len(s)} of {n} plants reported"
p50 = statistics.median(x["round_trip"]["p50_ns"] for x in s) / 1e3
p99 = max(x["round_trip"]["p99_ns"] for x in s) / 1e3
p999 = max(x["round_trip"]["p999_ns"] for x in s) / 1e3
samples = sum(x["samples"] for x in s)
missed = 100 * sum(x["missed_deadlines"] for x in s) / samples
overruns = sum(x["overruns"] for x in s)
ratio = f"{float(mon) / float(count):.1f}" if mon and count and float(count) > 0 else ""
print(f"{n:8d} {p50:10.0f} {p99:10.0f} {p999:12.0f} {missed:12.3f} {overruns:10d} {mon:>16} {count:>16} {ratio:>8}")
PY
done
