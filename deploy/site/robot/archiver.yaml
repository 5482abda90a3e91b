# Site configuration of archiver on the robot (mounted at /etc/pipescan/archiver.yaml; not in the image).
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
drain_timeout_s: 60.0             # it outlives the base archiver's last fetches (it waits for them)
settings:                         # the service's own settings; defaults from services/archiver/config.py
  path: /var/lib/pipescan/robot.mcap   # in the archive volume (compose.yaml)
  archive: robot                  # its own queryable and token: pipescan/<robot>/archives/robot
