#!/usr/bin/env bash
# Where an exploration's nodes come from, as README "Graph learning" (session 36) quotes it:
# for each run folder DIR (`vg explore --out DIR`, which records the true poses), the
# nodes added in each WINDOW seconds of exploration and how far each lay from the
# nearest node taken before it (true poses from `vg graph export`, never seen by the
# learner): the median, and how many lay within t_d and within t_d / 2 of one; then how
# many each of the learner's rules took (the `rule` graph.bin records: all_far,
# learned_far, reanchor; "unknown" for nodes of a graph saved before rules were kept).
#
#   bash scripts/node-growth.sh WINDOW DIR...
#   (`vg` is $VG, else the release build in $CARGO_TARGET_DIR or target/)
set -euo pipefail
if (($# < 2)); then
  echo "usage: bash scripts/node-growth.sh WINDOW DIR..." >&2
  exit 2
fi
window="$1"
shift
if ! [[ "$window" =~ ^[0-9]+([.][0-9]+)?$ ]] || [[ "$window" =~ ^0+([.]0*)?$ ]]; then
  echo "node-growth.sh: WINDOW must be a positive number of seconds, not '$window'" >&2
  exit 2
fi
vg="${VG:-${CARGO_TARGET_DIR:-target}/release/vg}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
for dir in "$@"; do
  if [ ! -f "$dir/run.json" ]; then
    echo "node-growth.sh: $dir has no run.json (not a \`vg explore --out\` folder)" >&2
    exit 2
  fi
  t_d="$(python3 - "$dir/run.json" <<'PY'
import json, sys
try:
    print(float(json.load(open(sys.argv[1]))["t_d_m"]))
except (ValueError, KeyError, TypeError) as e:
    print(f"node-growth.sh: {sys.argv[1]}: cannot read t_d_m ({e!r})", file=sys.stderr)
    sys.exit(2)
PY
)" || exit 2
  "$vg" graph export "$dir" --format json --out "$work/graph.json"
  python3 - "$window" "$dir" "$work/graph.json" "$t_d" <<'PY'
import json, math, statistics, sys
window, folder, path, t_d = float(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4])
nodes = sorted(json.load(open(path))["nodes"], key=lambda n: n["t_s"])
if any("x_m" not in n for n in nodes):
    print(f"node-growth.sh: {folder}: the nodes have no recorded poses", file=sys.stderr)
    sys.exit(2)
windows, rules = {}, {}
for k, n in enumerate(nodes):
    near = min((math.hypot(n["x_m"] - m["x_m"], n["y_m"] - m["y_m"]) for m in nodes[:k]), default=None)
    w = int(n["t_s"] // window)
    windows.setdefault(w, []).append(near)
    by = rules.setdefault(w, {"all_far": 0, "learned_far": 0, "reanchor": 0})
    rule = n.get("rule", "unknown")
    by[rule] = by.get(rule, 0) + 1
for w in sorted(windows):
    d = [x for x in windows[w] if x is not None]
    median = f"{100 * statistics.median(d):.1f} cm" if d else "-"
    taken = ", ".join(f"{r} {c}" for r, c in rules[w].items())
    print(f"{folder}: {w * window:.0f}-{(w + 1) * window:.0f} s: {len(windows[w])} nodes; "
          f"nearest earlier node: median {median}, within t_d {sum(x < t_d for x in d)}, "
          f"within t_d / 2 {sum(x < t_d / 2 for x in d)}; taken by {taken}")
PY
done
