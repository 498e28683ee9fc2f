# As the demo, with the JVRC-1 humanoid standing in for p0.
namespace: jvrc1
zenoh: {mode: peer, router: "tcp/127.0.0.1:7448", listen: [tcp/127.0.0.1:0], multicast: false}
scenes:
  - {id: s0, persons: [p0, p1]}
robot: {name: jvrc1, stands_in_for: p0}
services:
  router:   {}
  ingest:   {source: "synthetic?n=24&seed=3&duration=6", rate_hz: 30}
  forecast: {checkpoint: default, device: cpu}
  retarget: {checkpoint: default}
  smooth:   {rate_hz: 500, stale_after_ms: 300}
  sim:      {rate_hz: 500}              # MuJoCo robot from the URDF: applies commands, publishes .../state
  recorder: {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}
