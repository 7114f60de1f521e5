#!/usr/bin/env bash
# Render a campaign's faces one scene at a time, resumably, at the lowest priority (a session can stop at any
# moment: a scene whose counts.part-K.json exists is done and skipped; a scene cut short is rendered again, to the
# same file names). When every scene is done, the parts are merged (counts.json, data.yaml).
#   OUT=~/.cache/firebim/faces-v5-render SCENES=44 JOBS=2 ARGS="--clutter 10 --clutter-crops 0.5" \
#     bash tools/train/render_faces.sh
# Then mix in the real photos' train split (tools/train/mix_data.py) and continue the campaign on the result.
set -euo pipefail
# a session of its own, so that its niceness below ranks it below the tests instead of niceing the caller's
if [ "${_FIREBIM_RENDER_SESSION:-}" != 1 ]; then _FIREBIM_RENDER_SESSION=1 exec setsid -w bash "$0" "$@"; fi
cd "$(dirname "$0")/../.."
OUT=${OUT:?OUT: the dataset folder}
SCENES=${SCENES:-44}
[ "$SCENES" -ge 1 ] 2>/dev/null || { echo "SCENES=$SCENES: expected a number of scenes >= 1" >&2; exit 2; }
JOBS=${JOBS:-2}
ARGS=${ARGS:-}
mkdir -p "$OUT"
# one render per dataset: a second would write the same scenes at the same time
exec 9>"$OUT/.render.lock"
flock -n 9 || { echo "a render of $OUT is already running"; exit 0; }
# the session's own autogroup niceness ranks it against tests and other sessions (see campaign.sh)
echo 19 > /proc/self/autogroup 2>/dev/null || true
worker() {
  local j=$1
  for k in $(seq "$j" "$JOBS" $((SCENES - 1))); do
    [ -f "$OUT/counts.part-$k.json" ] && continue
    nice -n 19 .venv/bin/firebim synth-faces --out "$OUT" --scenes "$SCENES" --part "$k/$SCENES" $ARGS \
      >> "$OUT/render.log" 2>&1 || { echo "scene $k failed (see $OUT/render.log)" >&2; return 1; }
  done
}
pids=()
for j in $(seq 0 $((JOBS - 1))); do worker "$j" & pids+=($!); done
rc=0; for p in "${pids[@]}"; do wait "$p" || rc=1; done
done_parts=$(find "$OUT" -maxdepth 1 -name 'counts.part-*.json' | wc -l)
echo "$done_parts of $SCENES scenes rendered in $OUT"
if [ "$rc" = 0 ] && [ "$done_parts" = "$SCENES" ]; then .venv/bin/firebim synth-faces --out "$OUT" --merge; fi
exit $rc
