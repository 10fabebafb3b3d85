# Sourced by the loop-latency scripts (spin-latency.sh, placing-latency.sh), with `vg`
# set to the binary: a work folder removed on exit (with the deployment `pid` names, if
# one is still running: Ctrl-C), and a short calibration in "$work/cal" so that each
# deployment explores from its first frame.
work="$(mktemp -d)"
pid=""
cleanup() {
  [ -n "$pid" ] && kill -INT "$pid" 2>/dev/null && wait "$pid" 2>/dev/null
  rm -rf "$work"
}
trap cleanup EXIT
"$vg" explore --calibration-segments 50 --duration 10 --out "$work/cal" --json >/dev/null 2>&1
