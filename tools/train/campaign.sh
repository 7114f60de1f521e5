#!/usr/bin/env bash
# Continue the bundled model's training campaign in the background, niced, in its own process group
# (so tools/train/ctl.sh can pause it with its data loaders). HOURS (default 10) bounds this run;
# FACES is the dataset (default ~/.cache/firebim/faces-v2, made by `make faces` if missing; faces-v3 adds the
# real photos' train split: tools/train/mix_data.py). TRAIN_ARGS go to train.py as they are, e.g. the
# schedule: TRAIN_ARGS="--lr0 0.004 --planned-images 160000".
set -euo pipefail
cd "$(dirname "$0")/../.."
HOURS=${HOURS:-10}
FACES=${FACES:-$HOME/.cache/firebim/faces-v2}
# promotion gate: the reference (classic) look's validation faces; a checkpoint must not score below the
# bundled model there to replace it
GUARD=${GUARD:-$HOME/.cache/firebim/faces-classic-val}
GUARD_ARG=""; [ -f "$GUARD/counts.json" ] && GUARD_ARG="--guard-data $GUARD"
# and the product's own judgement before a checkpoint replaces the bundled model (tools/promote_check.py)
PROMOTE_ARG=""; [ -x .venv/bin/python ] && PROMOTE_ARG="--promote-check"
mkdir -p build
if [ -f build/train.pid ] && kill -0 "$(cat build/train.pid)" 2>/dev/null; then
  echo "a campaign is already running (pid $(cat build/train.pid)); tools/train/ctl.sh status"; exit 0
fi
RESUME=""; [ -f models/firebim-yolov8n-seg.pt ] && RESUME=--resume
setsid nice -n 15 .venv-train/bin/python tools/train/train.py --data "$FACES" $RESUME $GUARD_ARG $PROMOTE_ARG --hours "$HOURS" ${TRAIN_ARGS:-} \
  > build/train.log 2>&1 < /dev/null &
echo $! > build/train.pid
# `nice` alone does not make the campaign yield: with the kernel's autogroup scheduling (on here) nice ranks
# processes only within their session, and setsid gave the campaign a session of its own, so it took a full half of
# the machine from the tests and benchmarks beside it (session 10: SIFT on 6 frames took 17.2 s wall with it
# running, 9.2 s paused). The session's own niceness is what ranks it against other sessions.
# (Only once the child has its own session: before setsid runs, its group is this shell's.)
pid=$!
for _ in $(seq 20); do
  [ -r "/proc/$pid/autogroup" ] || break
  if [ "$(cut -d' ' -f1 "/proc/$pid/autogroup")" != "$(cut -d' ' -f1 /proc/$$/autogroup)" ]; then
    echo 19 > "/proc/$pid/autogroup" 2>/dev/null || true; break
  fi
  sleep 0.1
done
echo "training in the background (pid $pid, log build/train.log); tools/train/ctl.sh status|pause|resume|stop"
