#!/usr/bin/env bash
# Control a running training campaign (started by `make model` / tools/train/campaign.sh):
#   tools/train/ctl.sh pause    SIGSTOP the trainer and its data-loader processes (e.g. while tests run)
#   tools/train/ctl.sh resume   SIGCONT them
#   tools/train/ctl.sh status   running / paused / not running, and the last row of the learning curve
#   tools/train/ctl.sh stop     SIGTERM: it stops after the chunk in hand (the checkpoint is always complete)
set -euo pipefail
cd "$(dirname "$0")/../.."
PIDFILE=build/train.pid
pgid() { [ -f "$PIDFILE" ] && kill -0 "$(cat "$PIDFILE")" 2>/dev/null && ps -o pgid= -p "$(cat "$PIDFILE")" | tr -d ' '; }
case "${1:-status}" in
  pause)  g=$(pgid) || { echo "no training running"; exit 0; }; kill -STOP -- "-$g"; echo "paused (process group $g)";;
  resume) g=$(pgid) || { echo "no training running"; exit 0; }; kill -CONT -- "-$g"; echo "resumed (process group $g)";;
  stop)   g=$(pgid) || { echo "no training running"; exit 0; }; kill -CONT -- "-$g"; kill -TERM "$(cat "$PIDFILE")"
          echo "stopping after the current chunk";;
  status)
    if g=$(pgid); then
      st=$(ps -o stat= -p "$(cat "$PIDFILE")"); case "$st" in T*) echo "paused (pid $(cat "$PIDFILE"))";; *) echo "running (pid $(cat "$PIDFILE"))";; esac
      # the session's niceness (campaign.sh sets 19): what ranks the campaign against other work
      [ -r "/proc/$(cat "$PIDFILE")/autogroup" ] && echo "scheduling group: $(cat "/proc/$(cat "$PIDFILE")/autogroup")"
    else echo "not running"; fi
    [ -f models/training/curve.csv ] && tail -n 1 models/training/curve.csv | cut -d, -f1-15 || true;;
  *) echo "usage: $0 pause|resume|status|stop" >&2; exit 2;;
esac
