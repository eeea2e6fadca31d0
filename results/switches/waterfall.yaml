# The steps of the waterfall from the paper's Table 4 success to ours (analysis/waterfall.py;
# written by `python analysis/tables.py results/cpu --out results/cpu` as waterfall.md / .png).
#
# A step is one setting where the committed tables (results/cpu: the protocol before four rules
# were restored, policy seeds 0-2) differ from the paper's benchmark or the original code. Its
# effect is measured by two seed-0 sweeps in this folder that differ in that setting only:
#   base:   the folder of the cpu default (results/switches/<base>/index.jsonl)
#   switch: the folder of the same sweep with the setting flipped
#   paper:  which of the two runs has the paper's / original's setting (base or switch)
# A step whose folder is missing is "not measured" (no bar); `quoted` (method: text) gives the
# README's number of a run whose index is not committed (no bar either); a step without folders
# has no switch.
# `methods` limits a step to some methods (default: every method below).
# Update the steps when results/cpu is made again: a restored rule then stops being a difference.
profile: cpu
methods: [ssr_ccd, ssr_l2cd, transporter]
null_runs:       # base folder -> the same sweep run again (the noise floor)
  default_seed0: null_seed0
perturbation_runs:  # base folder -> runs of a change that should move nothing systematically
  default_seed0: [exact_rotation]   # the rotation mend (8ad6ecb): half-pixel ties read one pixel over
steps:
  - name: action grid
    why: "64 px (7 mm) x 8 rotations here; 224 px (2 mm) x 16 in the paper"
    base: default_seed0
    switch: grid_224
    paper: switch
    note: needs policies retrained on the paper's grid
  - name: trunk, optimiser, budget
    why: "small FCN, Adam, 10k training actions here; DenseNet-121, SGD, 40k in the paper"
    base: default_seed0
    switch: profile_paper
    paper: switch
    note: needs the GPU profile, profile=paper, and its policies
  - name: robot and simulator
    why: floating parallel-jaw gripper in PyBullet here; UR5 + RG2 in V-REP in the paper
    paper: switch
    note: no arm model here
  - name: demonstrations
    why: "scripted, pixel-exact demos here; a person clicking in the paper (drawn as click noise of 5 mm and 5 degrees)"
    base: demo_noise_0mm
    switch: demo_noise_5mm
    paper: switch
    note: "measured from the sigma-0 set (the same clicks as the default demos, made in today's world; the committed default demos were made before the place heights were restored, so their stack and vertical-square frames differ); no null run of that base, read it against the perturbation floor. At 10 mm / 10 degrees SSR-CCD falls 125 -> 97 of 200 (p = 0.008), unstack 49 -> 16"
  - name: the original code's SSR
    why: "the paper's SSR here; the original code's test loop in the paper (CCD: test-match reference, 6 mm smoothing, demo history copied from the current frame, no unstack grasp ASE, re-match at the demo action's rotation; L2CD: copied demo history)"
    base: default_seed0
    switch: original_code
    paper: switch
    methods: [ssr_ccd, ssr_l2cd]
    note: "method.options.original_code=true; its backprop during testing is not reproduced. Two of its parts were measured alone on results/cpu seed 0 (runs not committed): the test-match reference 115 -> 89 of 200, the smoothing 115 -> 126"
  - name: TransporterNet world
    why: the shared parallel-jaw world here; ravens with suction and changed friction in the paper
    paper: switch
    methods: [transporter]
    note: one world for every method
  - name: place release height
    why: "results/cpu let every block go 1.2 cm up; the original 5 cm (stack, vertical square) or 1 cm"
    base: default_seed0
    switch: uniform_release
    paper: base
  - name: test-scene redraws
    why: results/cpu redrew test scenes that started above progress 1; the original does not
    base: default_seed0
    switch: redraw_started
    paper: base
    note: "redraws change row and vertical-square scenes: pairs share a seed, not a scene"
  - name: no-change count
    why: results/cpu counted every action toward no_change; the original only grasps
    base: default_seed0
    switch: no_change_all
    paper: base
notes:
  - "A perturbation that should move nothing systematically, the rotation mend (exact_rotation, 8ad6ecb: 12-66 pixels per odd rotation read from the neighbouring pixel at half-pixel ties): SSR-CCD 27/29/49/23 -> 28/17/46/28, 128 -> 119 of 200, 73 discordant pairs (+32 / -41, p = 0.35), row alone 29 -> 17 (+7 / -19). So an SSR-CCD step's discordant count is to be read against about 73, not the same-machine null run's 0, and the row drops under the release and redraw switches (29 -> 14) are of the size this perturbation alone gives: seed 0's row default (29) looks like a lucky draw."
  - "Not steps (ours = the original code's): the SPOT-Q masks, the CCD tie-break (first pair), per-block tower yaws, dropped test-scene starts, the no-change cut-off."
  - "Progress scoring (--topple-scoring) changes progress only, never success: no step here."
