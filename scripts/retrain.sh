#!/usr/bin/env bash
# Retrains the tiny ReferTrack from nothing, end to end: expert data (with executed-command noise), Refer-QA, the mix,
# lerobot-train, DAgger rounds with the oracle (each: roll out the last checkpoint, label with the oracle, aggregate,
# mix, train again), then the results table of every method on the three val suites (training phrasing, held-out
# phrasing, the human-written set). Every knob is an environment variable; the defaults are the CPU-sized run.
#
#   make retrain                                     # the defaults below
#   R=outputs/smoke NAV_EPISODES=4 QA_IMAGES=20 STEPS=20 DAGGER_ROUNDS=1 DAGGER_EPISODES=2 EVAL_EPISODES=2 \
#     EPISODE_LENGTH=40 make retrain                 # a smoke run of every step in a few minutes
#   R=outputs/retrain FIRST_ROUND=2 make retrain      # go on with a run stopped after DAgger round 1
#
# Each command is also printed before it runs, so the run's log is its own recipe.
set -euo pipefail

BIN=${BIN:-.venv/bin}                 # where the console scripts are (lerobot-train, refertrack-*)
PY=${PY:-$BIN/python}
R=${R:-outputs/retrain}               # everything of the run goes under here
IMAGE_SIZE=${IMAGE_SIZE:-128}
NUM_SLOTS=${NUM_SLOTS:-8}
WORKERS=${WORKERS:-2}
NAV_EPISODES=${NAV_EPISODES:-100}     # expert episodes attempted (successful ones are kept)
NOISE=${NOISE:-0.2,0.05,0.4}           # std of the noise on the executed expert vx,vy,wz (labels stay the expert's)
START_YAW=${START_YAW:-0,25}          # degrees LO,HI: collection and DAgger starts turned this far from the target
# OracleConfig FIELD=VALUE changes of the labelling expert, space-separated (empty: the oracle as it is). The default
# is the observable expert of round 6: nothing of the target's future route or end point, no feed-forward of its
# velocity, so that the labels are a function of what the policy sees (README, round 6)
ORACLE_SET=${ORACLE_SET-safety_s=0.1 predict_s=0.1 end_range=-1 feedforward=0}
QA_IMAGES=${QA_IMAGES:-2000}          # Refer-QA composite images (the paper's recipe)
# Alike Refer-QA images: crowds of near copies of one person (README, "Identity and close range"), a second QA set
# pooled with the first in every mix. 0: none (round 7's recipe)
QA_ALIKE_IMAGES=${QA_ALIKE_IMAGES:-0}
QA_ALIKE_ARGS=${QA_ALIKE_ARGS-"--persons_range 2 5 --scale_range 0.35 1.0 --crowded_max_scale 0.7 --alike_prob 0.7"}
CLOSE_EPISODES=${CLOSE_EPISODES:-0}   # expert episodes that start close behind the target, merged into nav (0: none)
CLOSE_START=${CLOSE_START:-0.7,1.1}   # metres LO,HI behind the target at their start
QA_PER_NAV=${QA_PER_NAV:-2.0}         # Refer-QA frames per navigation frame in the mix
STEPS=${STEPS:-1500}                  # lerobot-train steps of the first model
DAGGER_ROUNDS=${DAGGER_ROUNDS:-3}   # round 7, checkpoints/refertrack_tiny_v4, ran three
DAGGER_EPISODES=${DAGGER_EPISODES:-50}
DAGGER_BETAS=${DAGGER_BETAS:-0.5,0.25,0}  # per round: P(a DAgger step executes the oracle, not the checkpoint)
ROUND_STEPS=${ROUND_STEPS:-$STEPS}    # lerobot-train steps of each DAgger round
ROUND_INIT=${ROUND_INIT:-last}        # a round starts from: "last" (the previous round's weights) or "scratch"
MAX_EPISODE_STEPS=${MAX_EPISODE_STEPS:-}   # cap of collection and DAgger episodes (empty: the env's 300)
EVAL_EPISODES=${EVAL_EPISODES:-100}
EPISODE_LENGTH=${EPISODE_LENGTH:-300}
DETECTOR=${DETECTOR:-sim}
BATCH_SIZE=${BATCH_SIZE:-16}
SAVE_FREQ=${SAVE_FREQ:-}              # checkpoint every this many steps (empty: only the last)
FIRST_ROUND=${FIRST_ROUND:-0}         # 0: from nothing; k >= 1: go on with the run in $R from DAgger round k (its data,
                                      # mixes and train0..train<k-1> stay as they are; round k's outputs are made anew)
BASELINES=${BASELINES-zero,servo,ibvs,oracle}          # baselines of the results tables (empty: checkpoints only)
INSTRUCTION_SETS=${INSTRUCTION_SETS-train heldout human}  # one table per set (empty: no evaluation)

run() { echo "+ $*" >&2; "$@"; }
cap=(); [ -n "$MAX_EPISODE_STEPS" ] && cap=(--max_episode_steps "$MAX_EPISODE_STEPS")
oracle=(); [ -n "$ORACLE_SET" ] && read -ra sets <<< "$ORACLE_SET" && oracle=(--oracle_set "${sets[@]}")
ckpt() { echo "$R/train$1/checkpoints/last/pretrained_model"; }
nav0="$R/nav"; [ "$CLOSE_EPISODES" -gt 0 ] && nav0="$R/nav_close"  # round 0's nav data
qa=("$R/qa"); [ "$QA_ALIKE_IMAGES" -gt 0 ] && qa+=("$R/qa_alike")  # the QA roots every mix pools
beta() { IFS=, read -ra b <<< "$DAGGER_BETAS"; echo "${b[$(($1 - 1))]:-${b[-1]}}"; }  # beta <round>
train() {  # train <round> <mix root> <steps> [<checkpoint to start from>]
  local init=()  # fine-tune: the checkpoint's policy config and weights; the run's settings stay the config file's
  [ -n "${4:-}" ] && init=(--policy.path="$4")
  run "$BIN/lerobot-train" --config_path=configs/train_tiny.json "${init[@]}" --dataset.root="$2" --steps="$3" \
      --batch_size="$BATCH_SIZE" --save_freq="${SAVE_FREQ:-$3}" --output_dir="$R/train$1"
}

mkdir -p "$R"
if [ "$FIRST_ROUND" -gt 0 ]; then
  [ "$FIRST_ROUND" -le "$DAGGER_ROUNDS" ] || { echo "FIRST_ROUND=$FIRST_ROUND > DAGGER_ROUNDS=$DAGGER_ROUNDS" >&2; exit 2; }
  for r in $(seq 0 $((FIRST_ROUND - 1))); do
    [ -f "$(ckpt "$r")/model.safetensors" ] || { echo "FIRST_ROUND=$FIRST_ROUND needs $(ckpt "$r"): not found" >&2; exit 2; }
  done
  for r in $(seq "$FIRST_ROUND" "$DAGGER_ROUNDS"); do  # a stopped round's outputs would make its commands refuse
    rm -rf "$R/dagger$r" "$R/dagger$r.parts" "$R/dagger${r}_agg" "$R/mix$r" "$R/train$r"
  done
else
run "$BIN/refertrack-collect" --output "$R/nav" --num_episodes "$NAV_EPISODES" --image_size "$IMAGE_SIZE" \
    --num_slots "$NUM_SLOTS" --workers "$WORKERS" --action_noise "$NOISE" --start_yaw_offset_deg "$START_YAW" \
    "${cap[@]}" "${oracle[@]}"
if [ "$CLOSE_EPISODES" -gt 0 ]; then  # seeds away from the nav collection's and the DAgger rounds'
  run "$BIN/refertrack-collect" --output "$R/close" --num_episodes "$CLOSE_EPISODES" --image_size "$IMAGE_SIZE" \
      --num_slots "$NUM_SLOTS" --workers "$WORKERS" --seed_start 500000 --start_distance_m "$CLOSE_START" \
      --action_noise "$NOISE" --start_yaw_offset_deg "$START_YAW" "${cap[@]}" "${oracle[@]}"
  run "$BIN/lerobot-edit-dataset" --operation.type merge --operation.repo_ids "['local/nav', 'local/close']" \
      --operation.roots "['$R/nav', '$R/close']" --new_repo_id local/nav_close --new_root "$R/nav_close"
fi
run "$BIN/refertrack-referqa" --output "$R/qa" --num_images "$QA_IMAGES" --image_size "$IMAGE_SIZE" --num_slots "$NUM_SLOTS"
if [ "$QA_ALIKE_IMAGES" -gt 0 ]; then
  read -ra alike <<< "$QA_ALIKE_ARGS"
  run "$BIN/refertrack-referqa" --output "$R/qa_alike" --num_images "$QA_ALIKE_IMAGES" --image_size "$IMAGE_SIZE" \
      --num_slots "$NUM_SLOTS" --seed 77 "${alike[@]}"
fi
run "$BIN/refertrack-mix" --nav "$nav0" --qa "${qa[@]}" --output "$R/mix0" --qa_per_nav "$QA_PER_NAV"
train 0 "$R/mix0" "$STEPS"
fi

first=$((FIRST_ROUND > 1 ? FIRST_ROUND : 1))
nav="$nav0"; [ "$first" -gt 1 ] && nav="$R/dagger$((first - 1))_agg"
for r in $(seq "$first" "$DAGGER_ROUNDS"); do
  run "$PY" -m lerobot_refertrack.data.dagger --policy_path "$(ckpt $((r - 1)))" --output "$R/dagger$r" \
      --num_episodes "$DAGGER_EPISODES" --seed_start $((100000 * r)) --image_size "$IMAGE_SIZE" \
      --num_slots "$NUM_SLOTS" --expert_mix "$(beta "$r")" --workers "$WORKERS" --aggregate "$nav" \
      --start_yaw_offset_deg "$START_YAW" "${cap[@]}" "${oracle[@]}"
  nav="$R/dagger${r}_agg"
  run "$BIN/refertrack-mix" --nav "$nav" --qa "${qa[@]}" --output "$R/mix$r" --qa_per_nav "$QA_PER_NAV"
  init=""; [ "$ROUND_INIT" = last ] && init="$(ckpt $((r - 1)))"
  train "$r" "$R/mix$r" "$ROUND_STEPS" "$init"
done

methods="$BASELINES"
for r in $(seq 0 "$DAGGER_ROUNDS"); do methods="${methods:+$methods,}round$r=$(ckpt "$r")"; done
for set in $INSTRUCTION_SETS; do
  run "$PY" -m lerobot_refertrack.bench.eval --methods "$methods" --splits STT,DT,AT --n-episodes "$EVAL_EPISODES" \
      --image-size "$IMAGE_SIZE" --num-slots "$NUM_SLOTS" --detector "$DETECTOR" --instructions "$set" \
      --episode-length "$EPISODE_LENGTH" --out "$R/eval_$set"
done
for set in $INSTRUCTION_SETS; do echo "table: $R/eval_$set/table.md" >&2; done
