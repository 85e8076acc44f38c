# @package _global_
# The cpu-budget comparison study: every method and ablation on walker_stand, three seeds, at
# budget=cpu (20k env frames, the `cpu` model, 5k updates). Not the paper's protocol (500k
# frames, size12M, train ratio 512): its tables say so in their captions. An untrained agent
# scores ~130 on walker_stand, a random policy 140.4 and a zero-action one 114.7; R2-Dreamer's
# seeds end between ~110 and ~450 at 20k frames (README, "Results at the cpu budget").
# The second task is cheetah_run (cpu_pilot.yaml: R2-Dreamer's final return 24.4x a random
# policy's, against 2.8x on walker_walk and 0 on reacher_easy). It joins env.task below once its
# 30 runs are committed: the tables read only env.task's runs, and a task with missing cells
# blanks the task averages (Table 3, the ablations) of every method without them. Until then a
# cell is trained with `phbench-train experiment=cpu_study env.task=cheetah_run method=<m>
# seed=<s>` and exported with `python reproduce/diagnose.py <its run folder>`. Its R2-Dreamer
# seed 0 is the pilot's run (same config: `experiment_name` is a runtime key), committed under
# cpu_study/ as a copy of results/scores/cpu_pilot/cpu/r2dreamer/cheetah_run/seed0/ whose
# summary and score name the folder they are filed under (reproduce/restate_summaries.py).
#   make study                                # trains what is missing, then every table/figure
#   phbench-train experiment=cpu_study method=ph_dreamer seed=0   # one cell
defaults:
  - override /budget: cpu
experiment_name: cpu_study        # results/runs/cpu_study/<method>/<task>/seed<k>/
# One torch thread per run, two runs at a time: on a 2-core AMD EPYC DreamerPro's single-threaded
# runs beside another trained 0.97 s per env frame (5.38 h per run), one run alone on two threads
# 0.60 s (walker_stand seed 2 from 7,278 frames): 2.06 frames/s for the two, 1.68 for the one.
# THREADS=2 STUDY_JOBS=1 ends a single run sooner (0.6x the wall time) at that loss of throughput.
torch_threads: 1
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      method: r2dreamer,dreamerv3,dreamer_infonce,dreamer_pro,hrssm,ph_dreamer,ph_dreamer_wo_implicit,ph_dreamer_wo_explicit,ph_dreamer_no_freeze,ph_dreamer_coupled
      env.task: walker_stand
      seed: range(0,3)
