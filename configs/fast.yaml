# A faster, less accurate setting: fewer candidates per joint and fewer pixels scored each.
#     python tools/track.py VIDEO --init INIT.json --out OUTDIR --config configs/fast.yaml
#
# Measured on this project's 2-core CPU (docs/RESULTS.md, third session): tools/bench_track.py
# gives 16.4 fps against 10.2 fps at the defaults; on the synthetic suite's first 200 frames
# (6 clips x 3 seeds, tools/compare_configs.py) the mean 2D error is 1.1 px higher (13.9 px
# against 12.8 px). Fourth session (the arm restart on in both): 11.4-13.8 fps against 9.0 fps.
# Sixth session (the edge term and joint limits on in both): 13.1 fps against 7.8 fps, and
# 11.51 px against 11.31 px on that protocol.
# Much of a frame's time is the fixed cost of its scoring rounds, so halving the candidates
# again gains little.
# Twentieth session (the defaults now two trackers in two worker processes; this file one):
# 12.95 fps against 8.18 at the defaults (one default tracker 8.34); on the protocol (6 clips x
# 6 seeds) 9.97 px against 8.41 for the defaults' pair and 9.26 for one default tracker. With
# `ensemble: 2` as well: 10.72 fps, 8.93 px.

candidates: 128
root_candidates: 128
eval_pixels: 128
ensemble: 1             # one tracker (the defaults run two, in two worker processes)
