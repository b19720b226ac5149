# torchtrack's default tracker settings (the same as torchtrack.config.TrackerConfig).
# Copy this file, change what you need, and pass it with --config FILE.

candidates: 512              # 2D candidate positions per joint and frame
root_candidates: 256         # candidates for the pelvis (translation and scale)
torso_share: 0.4             # share of candidates for spine, neck, head, shoulders and hips (searched narrowly)
beam: 2                      # hypotheses kept per level of a limb chain (shoulder->elbow->wrist)
turn_candidates: 64          # turns of the body about its vertical axis tried per frame, shoulders and hips together (0: off)
torso_depth: 0.7             # the chest's depth over its breadth: the torso's rectangles narrow as the body turns (0: off, flat)
template_pixels: 384         # cardboard pixels stored per segment
eval_pixels: 256             # of them, scored per candidate (a fixed random subset)
coarse_pixels: 0             # of those, scored in the coarse passes before each joint's fine pass (0, or eval_pixels or more: all)
fov_deg: 60.0                # horizontal field of view assumed without focal_px / calibration
root_scale_search: 0.04      # relative range of the root's scale searched per frame (0: fixed, as the paper)
depth_candidates: 48         # the root's depths tried again per frame, scored with the torso and head (0: off)
depth_reach: 0.02            # largest nudge per frame of the root's predicted depth towards the camera where the shins and head could run on past their ends (a body drawn too small; 0: off)
w_hist: 1.0                  # weight of the colour-histogram Bhattacharyya coefficient
w_layout: 1.0                # weight of the per-pixel colour agreement with the deformed template
w_foreground: 0.5            # weight of the share of foreground pixels under the template
see_through: 0.5             # an arm whose colours differ from the chest's (Bhattacharyya of their first-frame histograms below this) sees through the torso's rectangles where a pixel shows one of the arm's colours and none of the torso's: a bare forearm across the shirt (0: off)
w_explain: 0.3               # weight of the foreground a limb's candidate covers where no placed segment lies, times its 2D length over the bone's: a limb folded onto its parent or lying on the torso explains little (0: off)
w_edge: 0.2                  # weight of the share of edge pairs along the template's long sides that cross its outline: inner point of the part's colours, outer not (0: off)
hidden_score: 0.15           # match credited for a template's share that cannot be seen (hidden by a nearer part, claimed, outside the frame)
w_motion: 0.3                # motion prior: distance from the prediction, in search radii
w_length: 0.6                # prior on changes of a limb's 2D foreshortening between frames (elbows, wrists, knees)
w_length_torso: 1.0          # the same prior for the torso's joints (spine, neck, head, shoulders, hips)
w_length_ankles: 0.6         # the same prior for the ankles (0.3 for a subject walking side-on: the suite's walk 1.0 px better over nine seeds, the other clips within their noise)
w_depth: 0.2                 # continuity of each bone's depth between frames
foreshortening_bias: 0.05    # the written 3D pose reads each bone's 2D foreshortening this much nearer 1 (ends found a few px off make bones look shorter; 0: off)
w_limits: 0.3                # joint limits of the legs: a knee bends one way, a thigh swings back only so far (0: off)
w_facing: 1.0                # facing prior of the body's turn: a body that keeps walking faces the way it goes (0: off)
w_gait: 0.0                  # gait prior of the limbs: while walking, the two legs swing against each other, and so do the arms (0: off)
w_girdle: 0.3                # girdle prior: both hips keep their annotated line through the pelvis (one rigid bone) however the body turns (0: off)
torso_stiffness: 4.0         # how strongly neck / shoulders / hips keep their torso pose
leg_restart: 0.35            # unexplained share of the foreground below the pelvis that makes the legs be tried again from the annotated pose (0: never)
arm_restart: 0.2             # the same for the arms, in the box they can reach beside the torso, searched wider about the rest pose (0: never)
restart_every: 3             # frames between those checks (a lost limb stays lost for many frames)
foreground: true             # use a static-camera background model to weight pixels
smooth: 5                    # centred moving-average window applied to the output (0: off)
work_width: 960              # frames wider than this are tracked scaled down to it (the results stay in the video's pixels; 0: the video's own size)
ensemble: 2                  # trackers with seeds seed, seed+1, ... side by side, their outputs combined joint by joint, weighted by their match scores (1: one tracker; on the CPU the members run in `workers` processes at once, else K times the time)
workers: 0                   # processes the ensemble's members are stepped in, side by side (0: one per CPU core, up to ensemble; 1: all in this one; CPU only)
seed: 0
device: cpu
threads: 1                   # CPU threads scoring candidates (0: one per core, up to 4; 1 was faster on a busy 2-core machine)
