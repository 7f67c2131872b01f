#!/bin/bash
# The network impaired by the kernel against the seeded model (issue 20,
# item 6), run inside the VM (tests/vm/run.sh, Debian's kernel has netem):
# two network namespaces joined by a veth pair, the real-time plant
# (plant-sim serve --realtime) in one and the controller in the other, Zenoh
# over TCP between them; per delay d, one run with netem on both ends of
# the veth (each way: d plus a uniform jitter of up to d/2, as the
# robustness matrix's "delay d each way, jitter d/2" rows) and one run on
# the bare veth with the same link in the seeded model ([impairment], the
# plant's edge, several seeds). Both real time, in the same VM run: only
# their ratio means something (the guest is emulated). Writes one JSON line
# per run to OUT/results.jsonl.
#
#   tests/vm/run.sh --timeout 1500 --rwdir DIR -- tests/vm/netem.sh DIR RTG_DEMO REPO [DELAYS_MS] [SEEDS]
#
# Loss is left out on purpose: on TCP a dropped segment is retransmitted
# (200 ms and more), not lost, which is not what the seeded model's loss
# is (docs/robustness.md, "The kernel's network").
set -euo pipefail
out=$1 demo=$2 repo=$3
delays=${4:-"5 10 20"}
seeds=${5:-"1 2 3"}
law=irl
scenario="$out/netem-scenario.toml"
# paper-digital for 10 s with the widened acceptance age (10 samples), as
# the matrix's widened rows: at 1 sample a 10 ms link trips the watchdog.
sed -e 's/^duration_s = .*/duration_s = 10.0/' "$repo/scenarios/paper-digital.toml" |
  awk '{print} /^\[simulation\]/{print "command_max_age_samples = 10"}' > "$scenario"

ip netns add crane
ip netns add ctrl
ip link add veth-crane type veth peer name veth-ctrl
ip link set veth-crane netns crane
ip link set veth-ctrl netns ctrl
ip -n crane addr add 10.77.0.1/24 dev veth-crane
ip -n ctrl addr add 10.77.0.2/24 dev veth-ctrl
for ns in crane ctrl; do
  ip -n $ns link set lo up
  ip -n $ns link set "veth-$ns" up
done

# One real-time run: the plant in its namespace, the controller in the
# other; prints the plant's summary and the run's metrics as one line.
run() {
  local name=$1 scenario=$2 dir="$out/$1"
  rm -rf "$dir"; mkdir -p "$dir"
  ip netns exec crane "$demo" plant-sim serve --realtime --crane 1 --scenario "$scenario" \
    --record "$dir/plant.rtgrun" --listen tcp/10.77.0.1:7447 > "$dir/plant.json" 2> "$dir/plant.err" &
  local plant=$!
  # Its listener up, then the controller (the plant waits for the
  # controller's liveliness token before its first sample).
  for _ in $(seq 100); do
    ip netns exec crane ss -ltn | grep -q 10.77.0.1:7447 && break
    sleep 0.2
  done
  ip netns exec ctrl "$demo" controller --crane 1 --config "$scenario" --law $law \
    --telemetry-every 1 --until-plants-leave --record-dir "$dir/controller" \
    --connect tcp/10.77.0.1:7447 > "$dir/controller.json" 2> "$dir/controller.err" || true
  wait $plant || true
  local metrics
  metrics=$("$demo" evaluate --scenario "$scenario" --law $law --plant-record "$dir/plant.rtgrun" \
    --controller-record "$dir/controller/crane-1.rtgrun" 2> "$dir/evaluate.err" || echo null)
  echo "{\"run\": \"$name\", \"plant\": $(cat "$dir/plant.json" || echo null), \"metrics\": $metrics}" >> "$out/results.jsonl"
}

rm -f "$out/results.jsonl"
run bare "$scenario"
for d in $delays; do
  # netem: delay d + d/4 with a uniform jitter of d/4: uniform on [d, 1.5 d],
  # the seeded model's d plus uniform [0, d/2].
  mean=$(awk -v d="$d" 'BEGIN { printf "%.2f", d * 1.25 }')
  spread=$(awk -v d="$d" 'BEGIN { printf "%.2f", d * 0.25 }')
  for ns in crane ctrl; do
    tc -n $ns qdisc replace dev "veth-$ns" root netem delay "${mean}ms" "${spread}ms"
  done
  run "netem-$d" "$scenario"
  for ns in crane ctrl; do tc -n $ns qdisc del dev "veth-$ns" root; done
  for seed in $seeds; do
    seeded="$out/seeded-$d-$seed.toml"
    { cat "$scenario"; printf '\n[impairment]\nseed = %s\ndelay_ms = %s\njitter_ms = %s\n' "$seed" "$d" \
      "$(awk -v d="$d" 'BEGIN { print d / 2 }')"; } > "$seeded"
    run "seeded-$d-$seed" "$seeded"
  done
done
echo "netem: $(wc -l < "$out/results.jsonl") runs"
