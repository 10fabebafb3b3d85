#!/usr/bin/env bash
# The bridge's hop between two hosts, measured as README "Across hosts" quotes it: two
# network namespaces joined by a veth pair (root needed), the robot's share of
# launch/two-hosts.toml in one and the base's in the other, realtime at 30 Hz; on the
# base, `vg trace` reads the hop traces of the 72-sample ring (vision/ring), of the
# 256×256 frame (camera/frame) and of the loop's end (robot/motion), and a second pair
# of bridges estimates the clock offset by pings where the truth is 0 (one machine).
#
#   sudo bash scripts/two-hosts-latency.sh [SECONDS] [BUILD]   (default 60, release)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
seconds="${1:-60}"
bin="target/${2:-release}"
tag="$$"
r="vgm${tag}r" b="vgm${tag}b" ri="vgmr${tag}" bi="vgmb${tag}"
out="$(mktemp -d)"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  sleep 2
  ip netns del "$r" 2>/dev/null || true
  ip netns del "$b" 2>/dev/null || true
  rm -rf "$out"
}
trap cleanup EXIT
ip netns add "$r"; ip netns add "$b"
ip link add "$ri" type veth peer name "$bi"
ip link set "$ri" netns "$r"; ip link set "$bi" netns "$b"
ip -n "$r" addr add 10.212.0.1/24 dev "$ri"; ip -n "$b" addr add 10.212.0.2/24 dev "$bi"
for ns in "$r" "$b"; do ip -n "$ns" link set lo up; done
ip -n "$r" link set "$ri" up; ip -n "$b" link set "$bi" up

"$bin/vg" world render --help >/dev/null  # the build is there
cal="$out/calibration.json"
"$bin/vg" explore --duration 10 --calibration-segments 200 --out "$out/cal" >/dev/null 2>&1
cp "$out/cal/calibration.json" "$cal"
common=(launch launch/two-hosts.toml --clock realtime --zenoh-prefix vgm --calibration "$cal")
ip netns exec "$r" env VG_BUS_SPACE=vgm-robot "$bin/vg" "${common[@]}" --host robot \
  --prefix vgm-r --zenoh-listen tcp/10.212.0.1:7447 --out "$out/robot" 2>"$out/robot.log" &
pids+=($!)
ip netns exec "$b" env VG_BUS_SPACE=vgm-base "$bin/vg" "${common[@]}" --host base \
  --prefix vgm-b --zenoh-connect tcp/10.212.0.1:7447 --out "$out/base" 2>"$out/base.log" &
pids+=($!)
# The clock-offset probe: a pair of bridges that estimate by pings on one boot.
ip netns exec "$r" env VG_BUS_SPACE=vgm-pr "$bin/vg-bridge" --host probe-r --key-prefix vgp \
  --prefix vgp-r --estimate-offset --zenoh-listen tcp/10.212.0.1:7448 2>"$out/probe-r.log" &
pids+=($!)
ip netns exec "$b" env VG_BUS_SPACE=vgm-pb "$bin/vg-bridge" --host probe-b --key-prefix vgp \
  --prefix vgp-b --estimate-offset --zenoh-connect tcp/10.212.0.1:7448 2>"$out/probe-b.log" &
pids+=($!)
report='
import json, sys
r = json.load(sys.stdin)
print("frames", r["frames"], "end-to-end p50/p99 us", r["end_to_end"]["p50_us"], r["end_to_end"]["p99_us"])
for s in r["stages"]:
    print("  %-7s p50 %7.0f us  p99 %7.0f us   (after its wake-up: p50 %7.0f us  p99 %7.0f us)" % (
        s["stage"], s["p50_us"], s["p99_us"], s["compute"]["p50_us"], s["compute"]["p99_us"]))
'
sleep 8
for topic in vision/ring camera/frame robot/motion; do
  echo "== $topic"
  ip netns exec "$b" env VG_BUS_SPACE=vgm-base "$bin/vg" trace --prefix vgm-b --topic "$topic" \
    --seconds "$seconds" --json | python3 -c "$report"
done
echo "== clock offset estimates (truth: 0)"
grep -h "clock reads" "$out/probe-r.log" "$out/probe-b.log" | tail -4

# The same hop with the CPUs otherwise idle: on the robot only the camera and unwarping,
# on the base only the bridge (the deployment above shares 2 cores with every stage).
for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
pids=()
sleep 3
ip netns exec "$r" env VG_BUS_SPACE=vgm-ir "$bin/vg-driver-sim" --prefix vgi-r --clock realtime \
  2>"$out/idle-sim.log" &
pids+=($!)
ip netns exec "$r" env VG_BUS_SPACE=vgm-ir "$bin/vg-unwarp" --prefix vgi-r 2>"$out/idle-unwarp.log" &
pids+=($!)
ip netns exec "$r" env VG_BUS_SPACE=vgm-ir "$bin/vg-bridge" --host robot --prefix vgi-r \
  --key-prefix vgi --send camera/frame,vision/ring --zenoh-listen tcp/10.212.0.1:7449 \
  2>"$out/idle-r.log" &
pids+=($!)
ip netns exec "$b" env VG_BUS_SPACE=vgm-ib "$bin/vg-bridge" --host base --prefix vgi-b \
  --key-prefix vgi --receive camera/frame,vision/ring --zenoh-connect tcp/10.212.0.1:7449 \
  2>"$out/idle-b.log" &
pids+=($!)
sleep 4
for topic in vision/ring camera/frame; do
  echo "== idle: $topic"
  ip netns exec "$b" env VG_BUS_SPACE=vgm-ib "$bin/vg" trace --prefix vgi-b --topic "$topic" \
    --seconds "$seconds" --json | python3 -c "$report"
done
