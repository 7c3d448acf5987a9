#!/bin/bash
# The reach task on demonstrations the defaults were not tuned on: LASA shapes laid into the arm's
# workspace, recorded as ROS 1 bags (fmt ros1) or ROS 2 bags (mcap, sqlite3), then through the CLI:
# ingest -> fit (defaults) -> simulate --task reach (dynamic and none). Run from the repo root:
#
#   benchmarks/reach_lasa_bags.sh OUTDIR TRIALS SHAPE:FMT:LAYOUT:YAW:SIZE ...
#   e.g. benchmarks/reach_lasa_bags.sh /tmp/lasa 40 Snake:mcap:s:-20:0.3 CShape:ros1:u:0:0.3
#
# LAYOUT s = pipeline.ingest.synth.lasa_reaches (a plane tilted 60 deg up towards the base, turned
# YAW deg, larger side SIZE m), u = tests/_reach_util.lasa_reach_demos (a plane 20 deg from
# vertical, extent SIZE m). docs/simulation.md lists the figures of the 14-shape run.
set -u
PY=${PY:-.venv/bin/python}
PIPE=${PIPE:-.venv/bin/pipeline}
O=$1; N=$2; shift 2
mkdir -p $O
for spec in "$@"; do
  IFS=: read shape fmt layout yaw size <<< "$spec"
  d=$O/${shape}_${fmt}_${layout}${yaw}
  rm -rf $d; mkdir -p $d
  $PY - "$shape" "$fmt" "$layout" "$yaw" "$size" "$d" <<'PY'
import sys
import numpy as np
from pathlib import Path
sys.path.insert(0, ".")
from pipeline.ingest.synth import POSE, Topic, stack, lasa_reaches, write_ros1, write_ros2, Reach
shape, fmt, layout, yaw, size, d = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4]), float(sys.argv[5]), Path(sys.argv[6])
if layout == "s":
    reaches = lasa_reaches(shape, yaw_deg=yaw, size=size, seed=11, demos=(0, 1, 2, 3, 4, 5, 6))
else:
    from tests._reach_util import lasa_reach_demos
    dem = lasa_reach_demos(shape, extent=size)
    rng = np.random.default_rng(5)
    reaches, t0 = [], 0.0
    for t, x, v in dem.split():
        reaches.append(Reach(t0 + t - t[0], x + rng.normal(0, 0.0005, x.shape))); t0 += t[-1] - t[0] + 1.5
stamps, x = stack(reaches)
if fmt == "ros1":
    write_ros1(d / "demos.bag", [Topic("/hand/pose", POSE, stamps, x)], compression="lz4")
else:
    write_ros2(d / "demos_ros2", [Topic("/hand/pose", POSE, stamps, x)], storage="mcap" if fmt == "mcap" else "sqlite3")
PY
  src=$d/demos.bag; [ -e $src ] || src=$d/demos_ros2
  $PIPE ingest $src -o $d/demos.npz > $d/log 2>&1 && $PIPE fit $d/demos.npz -o $d/model.json >> $d/log 2>&1 && \
  $PIPE simulate --task reach -o $d/run --trials $N --model $d/model.json --avoidance dynamic --avoidance none --no-record --workers 2 >> $d/log 2>&1
  echo "== $spec rc=$?"; grep -E "^error|off the demos|success" $d/log | tail -n 4
done
