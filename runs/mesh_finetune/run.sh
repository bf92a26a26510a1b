#!/usr/bin/env bash
# Issue 39, item 7b: fine-tune the shipped 128x128 default on views of eight other branching airway meshes
# (randomised trees of the shipped mesh's kind; never the shipped mesh itself), then benchmark it on views of the
# shipped mesh. Resumable: every step skips what is done (generate and train resume; benchmarks are skipped
# when their JSON exists). Run from the repository root:  nohup bash runs/mesh_finetune/run.sh > runs/mesh_finetune/log.txt 2>&1 &
set -euo pipefail
P=.venv/bin/probemde
D=runs/mesh_finetune
export PROBEMDE_NO_PROGRESS=1
[ -f $D/meshes/tree_8.ply ] || .venv/bin/python -m probemde_core.sim.sample_meshes $D/meshes --trees 1:9
meshes=(); for i in 1 2 3 4 5 6 7 8; do meshes+=(--mesh $D/meshes/tree_$i.ply); done
$P generate --out data/mesh_trees "${meshes[@]}" --mesh-frame RAS --scenes 120 --views 4 --resolution 128
$P train --data data/mesh_trees --out $D/standard_trees --profile standard --init-from standard \
    --dense-clusters 0.25 --epochs 1 --max-frames 400 --no-rgb-only --threads 2
# the fine-tuned ensemble keeps the shipped RGB-only model
W=$D/weights_trees
mkdir -p $W && cp -r $D/standard_trees/member_* $W/ && cp src/probemde_core/probemde_core/weights/standard/rgb_only* -r $W/ \
    && .venv/bin/python - "$D/standard_trees/ensemble.json" "$W/ensemble.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1])); d["rgb_only"] = "rgb_only"; json.dump(d, open(sys.argv[2], "w"), indent=1)
PY
[ -f $D/val_before.json ] || $P benchmark --scene-kind mesh --split val --seeds 100000:100020 \
    --json $D/val_before.json --markdown $D/val_before.md
[ -f $D/val_after.json ] || $P benchmark --scene-kind mesh --split val --seeds 100000:100020 --weights $W \
    --json $D/val_after.json --markdown $D/val_after.md
[ -f $D/val_arm.json ] || $P benchmark --scene-kind mesh --probe arm --split val --seeds 100000:100010 \
    --strategies random,spaced_random,farthest_point,probemde,lookahead --json $D/val_arm.json --markdown $D/val_arm.md
# the held-out views, run once (2026-12-24, test block 201430-201449): before and after, side by side
[ -f $D/test_201430_shipped.json ] || $P benchmark --scene-kind mesh --seeds 201430:201450 \
    --json $D/test_201430_shipped.json --markdown $D/test_201430_shipped.md
[ -f $D/test_201430_trees.json ] || $P benchmark --scene-kind mesh --seeds 201430:201450 --weights $W \
    --json $D/test_201430_trees.json --markdown $D/test_201430_trees.md
echo done
