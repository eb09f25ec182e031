#!/usr/bin/env bash
# The README's main job: set up, then run the toolkit on the bundled sample bag.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
echo
echo "== offroad-data inspect sample_data/sample.bag"
offroad-data inspect sample_data/sample.bag --png out/sample_drive.png
echo
echo "== offroad-data simulate (a fresh 3 s drive through pits, ROS2)"
offroad-data simulate --out out/pits_ros2 --scenario negative-obstacles --duration 3 \
  --scan-rate 2 --format ros2 --seed 1 --overwrite --quiet
offroad-data inspect out/pits_ros2
echo
echo "== offroad-data map --bag sample_data/sample.bag"
offroad-data map --bag sample_data/sample.bag --out out/sample_map --overwrite --quiet
head -3 out/sample_map/poses.tum
echo
echo "== offroad-data build --bag sample_data/sample.bag (scene windows as Parquet shards)"
offroad-data build --bag sample_data/sample.bag --out out/sample_shards --overwrite --quiet
offroad-data validate out/sample_shards
offroad-data inspect out/sample_shards
offroad-data render out/sample_shards --out out/sample_scenes.png --grid 1x3
echo
echo "== offroad-data synth: avoid, cross-blocking, cross-all demonstrations of the same scenes"
for behavior in avoid cross-blocking cross-all; do
  offroad-data synth out/sample_shards --behavior "$behavior" --out "out/sample_$behavior" \
    --overwrite --quiet
done
scene=$("${PYTHON:-python3}" -c "from offroad_data.dataset.shards import read_scenes; \
print(read_scenes('out/sample_shards').column('scene_id')[1])")
offroad-data inspect out/sample_shards out/sample_avoid out/sample_cross-blocking \
  out/sample_cross-all --scene "$scene"
offroad-data render out/sample_shards out/sample_avoid out/sample_cross-blocking \
  out/sample_cross-all --scene "$scene" --out out/sample_behaviours.png
echo
echo "== offroad-irl train out/sample_shards (a short run; the paper's settings but lr 3e-3)"
offroad-irl train out/sample_shards --out out/sample_run --config sample_data/sample_train.toml \
  --overwrite --quiet
offroad-irl eval out/sample_run out/sample_shards --split train
offroad-irl plan out/sample_run out/sample_shards --out out/sample_plan.png
echo
echo "== offroad-irl costmap: that cost function over the whole drive (GeoTIFF in UTM, PNG), then"
echo "   the drive replayed as the vehicle saw it (a bag with the cost map and path per sweep)"
offroad-irl costmap out/sample_run --bag sample_data/sample.bag --out out/sample_costmap \
  --overwrite --quiet
offroad-irl costmap out/sample_run --bag sample_data/sample.bag --out out/sample_replay \
  --online --video out/sample_replay.mp4 --overwrite --quiet
echo
echo "== a short version of the study (docs/results/): a cost function from the cross-all"
echo "   demonstrations beside the one from the expert's, on the same scenes"
offroad-irl train out/sample_cross-all --out out/sample_run_cross_all \
  --config sample_data/sample_train.toml --overwrite --quiet
offroad-irl eval out/sample_run_cross_all out/sample_cross-all --split train
echo "full study: offroad-irl experiment --config experiments/paper.toml --out results/ (docs/results/)"
