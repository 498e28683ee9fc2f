# The demo: everything on one host, synthetic two-person scene, TIAGo++ in the role of p1.
# `echo-hri demo` (= `echo-hri launch deploy/demo.yaml --summary --duration 20`).
namespace: demo
zenoh:
  mode: peer                        # every service a peer; they meet at the router, then link directly
  router: tcp/127.0.0.1:7447        # `echo-hri run router` listens here (multicast scouting is off)
  listen: [tcp/127.0.0.1:0]         # where a peer accepts direct links (any free port)
  multicast: false
scenes:
  - {id: s0, persons: [p0, p1]}
robot: {name: tiago_dual, stands_in_for: p1}   # URDF: ../shared/robots, else example-robot-data
services:
  router:   {}
  ingest:   {source: "synthetic?n=24&seed=7&duration=6", rate_hz: 30}
  # hri: retarget (default): a retarget service turns p1's forecast into the robot's target (one
  # polish step on the network's joint angles). The alternative `hri: shared` (the forecast worker
  # makes the targets, no retarget service) is as accurate on TIAGo++'s limb directions (SBU test,
  # 20.06 / 23.60 vs 20.07 / 23.73 deg at 0.5 / 1.0 s) but capture -> command takes twice as long
  # here (p50 12.5 vs 5.7 ms, bench/pipeline_bench.py --hri), so the demo retargets; docs/robots.md.
  forecast: {checkpoint: default, device: cpu}
  retarget: {checkpoint: default}
  smooth:   {rate_hz: 200, stale_after_ms: 300}
  sim:      {rate_hz: 200}              # MuJoCo robot from the URDF: applies commands, publishes .../state
  recorder: {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}
hosts: {}
