# Site configuration of defect_classifier on the base station (mounted at /etc/pipescan/defect_classifier.yaml; not in the image).
robot: pig-01
bus:
  mode: client
  connect: ["tcp/127.0.0.1:7447"]
  store_forward:
    subscribe: ["raw/*", "state/*", "cmd/*", "inspection/*"]
    publish: ["analysis/rescan"]  # the robot controller waits for these at its barriers
    late_joiner_history: true     # also fetch what was published before the first contact
    history_max_age_s: 300
    cache_samples: 20000
health_period_s: 1.0
restore_archive: base            # state from the log: this side's own archive
fill_gaps: true                  # a hole the link's recovery left (a partition past the cache)
fill_gaps_archive: robot         # ... is fetched from the robot's archive before the stream goes on
drain_timeout_s: 10.0
settings: {}                      # the service's own settings; defaults from services/defect_classifier/config.py
