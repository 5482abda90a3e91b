# Site configuration of pose_estimator on the robot (mounted at /etc/pipescan/pose_estimator.yaml; not in the image).
robot: pig-01
bus:
  mode: client                    # through the robot's router only (it holds the ACL and the link)
  connect: ["tcp/127.0.0.1:7447"]
  store_forward:
    # everything the base station consumes from the robot crosses the link with a cache and recovery
    publish: ["raw/*", "state/*", "cmd/*", "inspection/*"]
    subscribe: ["analysis/rescan"]
    cache_samples: 20000          # per stream: 200 s of IMU at 100 Hz
health_period_s: 1.0
restore_archive: robot           # state from the log: this side's own archive
drain_timeout_s: 10.0
settings: {}                      # the service's own settings; defaults from services/pose_estimator/config.py
