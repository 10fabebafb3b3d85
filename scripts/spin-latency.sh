#!/usr/bin/env bash
# The realtime loop's transport with and without spinning, as README "The loop's
# transport" quotes it: each of LAUNCHES (launch files, a comma-separated list; default
# launch/sim.toml) at 30 Hz, for each of LATENCIES
# (--cpu-latency-us: `off` or µs; a comma-separated list) with --spin-us 0 and with
# --spin-us S in each of MODES (--spin-mode: yield, idle; a comma-separated list),
# alternated ROUNDS times; a 15 s `vg trace` of each 6 s after it started, one line per
# run (transport share, all frames' and the median frame's; end-to-end p50; each
# stage's transport and compute p50; each process's spinning as a share of a core —
# with `idle`, the share of the time it kept the idle CPUs polling), and the graph's
# answering turns over the same frames (its `vg_graph::turn` debug events: how often the
# frame's pose, sensors or ring were still waiting when the home vector came, so that
# taking them fell in the graph's compute; the taking and the learner's step, p50).
#
#   bash scripts/spin-latency.sh [S] [ROUNDS] [BUILD] [MODES] [LATENCIES] [LAUNCHES]
#   (default 600, 3, release, yield, off,0, launch/sim.toml; binaries in
#   $CARGO_TARGET_DIR or target/)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
spin="${1:-600}"
rounds="${2:-3}"
vg="${CARGO_TARGET_DIR:-target}/${3:-release}/vg"
IFS=, read -r -a modes <<<"${4:-yield}"
IFS=, read -r -a latencies <<<"${5:-off,0}"
IFS=, read -r -a launches <<<"${6:-launch/sim.toml}"
source scripts/loop-trace-setup.sh
one() {
  local s="$1" mode="$3" latency="$4" file="$5" prefix="vg-spin-$$-$1-$2-$3-$4-$(basename "$5" .toml)"
  RUST_LOG=info,vg_graph::turn=debug "$vg" launch "$file" --log-format json \
    --clock realtime --spin-us "$s" --spin-mode "$mode" --cpu-latency-us "$latency" \
    --prefix "$prefix" --out "$work/out-$s-$2-$mode-$latency-$(basename "$file")" --calibration "$work/cal/calibration.json" --duration inf >"$work/launch.log" 2>&1 &
  pid=$!
  sleep 6
  "$vg" trace --prefix "$prefix" --seconds 15 --json >"$work/trace.json" 2>/dev/null
  kill -INT "$pid"; wait "$pid" || true; pid=""
  python3 - "$s" "$work/trace.json" "$mode" "$latency" "$work/launch.log" "$file" <<'PY'
import json, statistics, sys
spin, path, mode, latency, log, file = sys.argv[1:7]
d = json.load(open(path))
turns = []
for line in open(log):
    try:
        e = json.loads(line)
    except ValueError:
        continue
    # the trace's 15 s, 6 s in (frames at 30 Hz from the first)
    if e.get("target") == "vg_graph::turn" and 6 * 30 <= int(e["seq"]) < 21 * 30:
        turns.append((int(e["parts"]), int(e["take_us"]), int(e["step_us"])))
p50 = lambda xs: statistics.median(xs) if xs else float("nan")
waiting = sum(1 for t in turns if t[0] > 0) / max(len(turns), 1)
graph_turn = (f"graph turn: parts waiting {100 * waiting:.0f} % of {len(turns)} frames, "
              f"take p50 {p50([t[1] for t in turns]):.0f} µs, step p50 {p50([t[2] for t in turns]):.0f} µs")
stages = " ".join(f"{s['stage']} t{s['transport']['p50_us']:.0f}/c{s['compute']['p50_us']:.0f}"
                  for s in d["stages"])
spun = " ".join(f"{c['stage']} {100 * c['spin_share']:.1f}%" for c in d["counters"])
print(f"{file}: cpu latency {latency:>3}, spin {spin:>4} µs{'' if spin == '0' else ' ' + mode:<6}: frames {d['frames']}, transport share {d['transport_share']:.3f} (median frame {d['transport_p50_share']:.3f}), "
      f"end to end p50 {d['end_to_end']['p50_us']:.0f} µs | {stages} | spinning {spun} | {graph_turn}")
PY
}
for r in $(seq 1 "$rounds"); do
  for file in "${launches[@]}"; do
    for latency in "${latencies[@]}"; do
      one 0 "$r" yield "$latency" "$file"
      for mode in "${modes[@]}"; do
        one "$spin" "$r" "$mode" "$latency" "$file"
      done
    done
  done
done
