#!/usr/bin/env bash
# The realtime loop's transport with and without spinning, as README "The loop's
# transport" quotes it: launch/sim.toml at 30 Hz with --spin-us 0 and --spin-us S
# alternated ROUNDS times, a 15 s `vg trace` of each 6 s after it started, one line per
# run (transport share, all frames' and the median frame's; end-to-end p50; each stage's
# transport and compute p50; each process's spinning as a share of a core).
#
#   bash scripts/spin-latency.sh [S] [ROUNDS] [BUILD]   (default 600, 3, release)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
spin="${1:-600}"
rounds="${2:-3}"
vg="target/${3:-release}/vg"
source scripts/loop-trace-setup.sh
one() {
  local s="$1" prefix="vg-spin-$$-$1-$2"
  "$vg" launch launch/sim.toml --clock realtime --spin-us "$s" --prefix "$prefix" \
    --out "$work/out-$s-$2" --calibration "$work/cal/calibration.json" --duration inf \
    >"$work/launch.log" 2>&1 &
  pid=$!
  sleep 6
  "$vg" trace --prefix "$prefix" --seconds 15 --json >"$work/trace.json" 2>/dev/null
  kill -INT "$pid"; wait "$pid" || true; pid=""
  python3 - "$s" "$work/trace.json" <<'PY'
import json, sys
spin, path = sys.argv[1], sys.argv[2]
d = json.load(open(path))
stages = " ".join(f"{s['stage']} t{s['transport']['p50_us']:.0f}/c{s['compute']['p50_us']:.0f}"
                  for s in d["stages"])
spun = " ".join(f"{c['stage']} {100 * c['spin_share']:.1f}%" for c in d["counters"])
print(f"spin {spin:>5} µs: frames {d['frames']}, transport share {d['transport_share']:.3f} (median frame {d['transport_p50_share']:.3f}), "
      f"end to end p50 {d['end_to_end']['p50_us']:.0f} µs | {stages} | spinning {spun}")
PY
}
for r in $(seq 1 "$rounds"); do
  one 0 "$r"
  one "$spin" "$r"
done
