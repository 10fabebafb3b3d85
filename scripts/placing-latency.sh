#!/usr/bin/env bash
# The realtime loop's transport with the launch keys `priority` and `cpu`, as README
# "The loop's transport" quotes it: launch/sim.toml at 30 Hz without spinning, as
# shipped ("none"), with `priority = 10` on every process ("fifo") and with `cpu = 1` on
# every process ("one-cpu"), alternated ROUNDS times; a 15 s `vg trace` of each 6 s
# after it started, one line per run (transport share, all frames' and the median
# frame's; end-to-end p50; each stage's transport and compute p50).
#
#   bash scripts/placing-latency.sh [ROUNDS] [BUILD]   (default 3, release)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
rounds="${1:-3}"
vg="target/${2:-release}/vg"
source scripts/loop-trace-setup.sh
# Each [[process]] of the shipped file, given one more key.
python3 - launch/sim.toml "$work" <<'PY'
import sys
text = open(sys.argv[1]).read()
for mode, key in [("none", ""), ("fifo", "priority = 10\n"), ("one-cpu", "cpu = 1\n")]:
    parts = text.split("[[process]]")
    out = parts[0] + "".join("[[process]]" + p.rstrip("\n") + "\n" + key + "\n" for p in parts[1:])
    open(f"{sys.argv[2]}/{mode}.toml", "w").write(out)
PY
one() {
  local mode="$1" prefix="vg-placing-$$-$1-$2"
  "$vg" launch "$work/$mode.toml" --clock realtime --spin-us 0 --prefix "$prefix" \
    --out "$work/out-$mode-$2" --calibration "$work/cal/calibration.json" --duration inf \
    >"$work/launch.log" 2>&1 &
  pid=$!
  sleep 6
  "$vg" trace --prefix "$prefix" --seconds 15 --json >"$work/trace.json" 2>/dev/null
  kill -INT "$pid"; wait "$pid" || true; pid=""
  python3 - "$mode" "$work/trace.json" <<'PY'
import json, sys
mode, path = sys.argv[1], sys.argv[2]
d = json.load(open(path))
stages = " ".join(f"{s['stage']} t{s['transport']['p50_us']:.0f}/c{s['compute']['p50_us']:.0f}"
                  for s in d["stages"])
print(f"{mode:>8}: frames {d['frames']}, transport share {d['transport_share']:.3f} (median frame {d['transport_p50_share']:.3f}), "
      f"end to end p50 {d['end_to_end']['p50_us']:.0f} µs | {stages}")
PY
}
for r in $(seq 1 "$rounds"); do
  for mode in none fifo one-cpu; do one "$mode" "$r"; done
done
