# The edge term on: each rectangle's long sides are checked for its part's outline (pairs of
# points, the inner one of the part's colours and the outer one not), so that a template too
# small or too narrow for its part, lying inside a region of its own colour, scores worse.
#     python tools/track.py VIDEO --init INIT.json --out OUTDIR --config configs/edges.yaml
#
# Measured on this project's 2-core CPU (docs/RESULTS.md, fifth session): on the synthetic
# suite's first 200 frames (6 clips x 6 seeds, tools/compare_configs.py) the mean 2D error is
# 0.76 px lower than at the defaults (clutter 3.3 px lower, wave_plain 0.3), and on the full
# suite wave_plain comes to 4.8 px mean, p95 11.5 px, nothing lost. But on the jumping clip of
# the README demo (tools/demo.py --config configs/edges.yaml) the body is lost at the take-off
# in 2 of 5 seeds (42-43 px against at most 16.6 px at the defaults), so it is not the default.
# It costs about 12% of the frame time.

w_edge: 0.2
