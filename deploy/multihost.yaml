# Several hosts: a router on the "hub" host, clients elsewhere; two forecast workers split the
# scenes (shard 0/2, shard 1/2), so adding a host adds forecast capacity.
# On each host: `echo-hri launch deploy/multihost.yaml --host <name> --set zenoh.router=tcp/<hub-ip>:7447`.
# Clocks must be synchronised (chrony/PTP) for cross-host latency figures; zenoh stamps samples
# with its HLC (timestamping on).
namespace: lab
zenoh:
  mode: client                      # clients route through the router (no peer links across hosts)
  router: tcp/127.0.0.1:7447        # the hub's address; override per site with --set zenoh.router=...
  multicast: false
scenes: {count: 8, persons: [p0, p1], prefix: room}
robot: {name: tiago_dual, stands_in_for: p1, scene: room0}
services:
  router:     {}
  ingest:     {source: "synthetic?n=32&seed=1&duration=6", rate_hz: 30}
  forecast_a: {kind: forecast, scenes: "shard 0/2", checkpoint: default}
  forecast_b: {kind: forecast, scenes: "shard 1/2", checkpoint: default}
  retarget:   {checkpoint: default}
  smooth:     {rate_hz: 200, stale_after_ms: 300}
  recorder:   {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}
hosts:
  hub:     [router, ingest, recorder]
  gpu1:    [forecast_a]
  gpu2:    [forecast_b]
  robot:   [retarget, smooth]
