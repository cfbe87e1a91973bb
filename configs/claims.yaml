# The paper's claims, judged on the committed results by one command:
#
#   lerobot-dfx claims --spec=configs/claims.yaml --out=docs/results/claims.md
#
# It re-runs `lerobot-dfx report` on each result folder's runs/ (runs/<task>/<label>/s<seed>/, as
# `report --copy_runs=true` writes them; the report goes to the folder itself), then judges every claim on every
# task of its folders and writes docs/results/claims.md and docs/results/claims_summary.md (paste into a README).
#
# Effect: mean over the seeds both methods ran of the per-seed difference method - baseline (same seed: same
# initial networks and eval episodes), with a 95% percentile-bootstrap interval [lo, hi] over those seeds.
# Verdict rule:
#   supported     the interval lies entirely on the claimed side of 0 (greater: lo > 0; less: hi < 0)
#   contradicted  it lies entirely on the other side (greater: hi < 0; less: lo > 0)
#   not shown     otherwise, or fewer than min_seeds paired seeds (a percentile bootstrap over 2-4 seeds is too
#                 narrow to trust: with 2 seeds its interval is the range of two numbers)
#   not run       either method (or the folder, or the task) has no runs there
#   no_difference supported where the interval lies within [-margin, margin], contradicted where it lies entirely
#                 outside it, not shown otherwise
#
# A claim: name, method and baseline (a label or a list; every pair is judged), direction (greater | less |
# no_difference, default greater), metrics (auc: sample efficiency, the eval curve's average over the budget;
# final: the last eval score; default both), margin (no_difference only, in score units), results (names of the
# folders below; default all) and tasks (default every task those folders have). Labels are a sweep's:
# <preset> or <preset>_<variant> (configs/experiments/*.yaml).

min_seeds: 5
threshold: 0.8

results:
  - docs/results/builtin_compare   # two_route: the main comparison, the ablations and the component sizes
  - docs/results/lift_compare      # robomimic_lift
  - docs/results/can_compare       # robomimic_can
  - docs/results/can_compare_60k   # robomimic_can, the same runs extended to 60k env steps (can_compare_60k.yaml)
  - docs/results/lift_resfit       # robomimic_lift with ResFiT (configs/resfit/lift_cpu.yaml)

claims:
  - name: DF-ExpEnse beats vanilla DSRL
    method: dfexpense
    baseline: vanilla
    metrics: [auc, final]
    results: &main [builtin_compare, lift_compare, can_compare, can_compare_60k]

  - name: DF-ExpEnse beats vanilla under ResFiT
    method: dfexpense
    baseline: vanilla
    metrics: [auc, final]
    results: [lift_resfit]

  - name: DF-ExpEnse beats Max-Q
    method: dfexpense
    baseline: maxq
    metrics: [auc, final]
    results: *main

  - name: Max-Q below DSRL on manipulation
    method: maxq
    baseline: vanilla
    direction: less
    metrics: [auc, final]
    results: *main
    tasks: [robomimic_lift, robomimic_can]

  - name: BC-SR helps DF-ExpEnse
    method: dfexpense
    baseline: dfexpense_nobcsr
    metrics: [auc, final]
    results: &compare [builtin_compare, lift_compare, can_compare]

  - name: BC-SR helps Max-Q
    method: maxq_bcsr
    baseline: maxq
    metrics: [auc, final]
    results: *compare

  - name: fleet normalization helps
    method: dfexpense
    baseline: dfexpense_isolated
    metrics: [auc, final]
    results: *compare

  - name: min beats mean
    method: dfexpense
    baseline: dfexpense_mean
    metrics: [auc, final]
    results: *compare

  - name: argmax beats sampling
    method: dfexpense
    baseline: dfexpense_sample
    metrics: [auc, final]
    results: *compare

  - name: K=2 worse than K=5-10
    # dfexpense is K=10 (M=3, N=4): the other sizes vary one of them alone
    method: dfexpense_K2
    baseline: [dfexpense_K5, dfexpense]
    direction: less
    metrics: [auc, final]
    results: [builtin_compare]

  - name: M saturates
    # M=5 and M=7 within 0.05 success rate of the default M=3 (the paper: "comparable across all settings")
    method: [dfexpense_M5, dfexpense_M7]
    baseline: dfexpense
    direction: no_difference
    margin: 0.05
    metrics: [auc, final]
    results: [builtin_compare]

  - name: N<4 worse
    # fleets of 1 and 2 agents against the fleet of 4
    method: [dfexpense_N1, dfexpense_N2]
    baseline: dfexpense
    direction: less
    metrics: [auc, final]
    results: [builtin_compare]
    caveat: >-
      confounded with the number of updates. The budget counts the fleet's env steps and the learner takes
      gradient_steps updates per fleet decision round (as the DSRL reference takes its updates per vector-env
      step), so a fleet of N makes 4/N times the default's updates per env step (seed 0: N1 2,840 updates, N2
      1,375, N4 687, N8 344). The effect measured is mostly the updates', not the fleet normalization's.
