# Site configuration of archiver on the base station (mounted at /etc/pipescan/archiver.yaml; not in the image).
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
drain_timeout_s: 10.0
settings:                         # the service's own settings; defaults from services/archiver/config.py
  path: /var/lib/pipescan/base.mcap   # in the archive volume (compose.yaml)
  archive: base                   # its own queryable and token: pipescan/<robot>/archives/base
  fill_from: robot                # a seq range missing from a robot stream is fetched from the robot's archive
