# Fig. 13 of the paper: event detection ratio of regional events against the number of UAVs,
# their speed and the longest event duration (configs/paper.yaml, Table 1, otherwise).
#   swarmctl sweep configs/studies/fig13.yaml --out out/fig13 [--seeds N] [--cluster local:2]
# (swarmctl experiment runs figs. 11-13 from these files.)
base: ../paper.yaml
title: "Fig. 13: regional events"
events: [regional]
seeds: 20                    # the config's seed and the next 19: the same at every point
batch: 20                    # seeds per task (one simulator batch)
# algorithms: every one the base config can run (vf, vf-coverage, virfid, rw, rw-correlated)
sweeps:
  - name: uav_count
    label: number of UAVs
    vary:
      uav.count: {start: 10, stop: 100, step: 10}
  - name: speed
    label: UAV speed (m/s)
    vary:
      uav.speed_m_s: [5, 10, 15, 20, 25]
  - name: event_duration
    label: max event duration dT_max (s)
    vary:
      events.dt_max_s: [10, 20, 30, 40, 50, 60]
