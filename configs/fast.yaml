# A faster, less accurate setting: fewer candidates per joint and fewer pixels scored each.
#     python tools/track.py VIDEO --init INIT.json --out OUTDIR --config configs/fast.yaml
#
# Measured on this project's 2-core CPU (docs/RESULTS.md): tools/bench_track.py gives 11.4 to
# 13.4 fps against 8.2 fps at the defaults (about 1.5x); on the synthetic suite's first 90
# frames (6 clips x 3 seeds, tools/compare_configs.py) the mean 2D error is 1.4 px higher
# (10.7 px against 9.4 px). Most of a frame's time is the fixed cost of about 30 scoring
# rounds, so halving the candidates again gains little.

candidates: 128
root_candidates: 128
eval_pixels: 128
