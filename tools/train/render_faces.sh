#!/usr/bin/env bash
# Render a campaign's faces one scene at a time, resumably, at the lowest priority (a session can stop at any
# moment: a scene whose counts.part-K.json exists is done and skipped; a scene cut short is rendered again, to the
# same file names). When every scene is done, the parts are merged (counts.json, data.yaml).
#   OUT=~/.cache/firebim/faces-v5-render SCENES=44 JOBS=2 ARGS="--clutter 10 --clutter-crops 0.5" \
#     bash tools/train/render_faces.sh
# Then mix in the real photos' train split (tools/train/mix_data.py) and continue the campaign on the result.
# SPLIT=val renders only the dataset's validation scenes, SPLIT=train only its training scenes (default all: a
# dataset that takes its validation faces from another's needs only its own training scenes, and that other's
# validation scenes); the parts done are merged when the scenes asked for are all done.
set -euo pipefail
# a session of its own, so that its niceness below ranks it below the tests instead of niceing the caller's
if [ "${_FIREBIM_RENDER_SESSION:-}" != 1 ]; then _FIREBIM_RENDER_SESSION=1 exec setsid -w bash "$0" "$@"; fi
cd "$(dirname "$0")/../.."
OUT=${OUT:?OUT: the dataset folder}
SCENES=${SCENES:-44}
[ "$SCENES" -ge 1 ] 2>/dev/null || { echo "SCENES=$SCENES: expected a number of scenes >= 1" >&2; exit 2; }
JOBS=${JOBS:-2}
ARGS=${ARGS:-}
SPLIT=${SPLIT:-all}
case "$SPLIT" in
  all) ids=$(seq 0 $((SCENES - 1))) ;;
  val|train)
    case " $ARGS " in *" --val-fraction "*) echo "SPLIT=$SPLIT: not with --val-fraction in ARGS" >&2; exit 2 ;; esac
    ids=$(.venv/bin/python -c "import sys; from firebim.world.faces import val_scene_ids as v; n = int(sys.argv[1]); \
val = set(v(n)); print(*[k for k in range(n) if (k in val) == (sys.argv[2] == 'val')])" "$SCENES" "$SPLIT") ;;
  *) echo "SPLIT=$SPLIT: expected all, val or train" >&2; exit 2 ;;
esac
ids=($ids)
mkdir -p "$OUT"
# one render per dataset: a second would write the same scenes at the same time
exec 9>"$OUT/.render.lock"
flock -n 9 || { echo "a render of $OUT is already running"; exit 0; }
# the session's own autogroup niceness ranks it against tests and other sessions (see campaign.sh)
echo 19 > /proc/self/autogroup 2>/dev/null || true
worker() {
  local j=$1 i k
  for ((i = j; i < ${#ids[@]}; i += JOBS)); do
    k=${ids[$i]}
    [ -f "$OUT/counts.part-$k.json" ] && continue
    nice -n 19 .venv/bin/firebim synth-faces --out "$OUT" --scenes "$SCENES" --part "$k/$SCENES" $ARGS \
      >> "$OUT/render.log" 2>&1 || { echo "scene $k failed (see $OUT/render.log)" >&2; return 1; }
  done
}
pids=()
for j in $(seq 0 $((JOBS - 1))); do worker "$j" & pids+=($!); done
rc=0; for p in "${pids[@]}"; do wait "$p" || rc=1; done
done_parts=0; for k in "${ids[@]}"; do [ -f "$OUT/counts.part-$k.json" ] && done_parts=$((done_parts + 1)); done
echo "$done_parts of the ${#ids[@]} scenes asked for ($SPLIT of $SCENES) rendered in $OUT"
if [ "$rc" = 0 ] && [ "$done_parts" = "${#ids[@]}" ]; then .venv/bin/firebim synth-faces --out "$OUT" --merge; fi
exit $rc
