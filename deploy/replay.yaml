# A recording as the source: ingest plays the skeletons of an MCAP file (resampled to 30 Hz, looped)
# through the live forecaster and retargeter. By default the latest demo run (`echo-hri demo`
# links recordings/demo-latest.mcap to its recording); pick another file with
#   echo-hri launch deploy/replay.yaml --set services.ingest.source=mcap:recordings/demo-....mcap
# (or publish a recording's messages with `echo-hri replay FILE --profile deploy/replay.yaml --restamp`:
# live stages reject the original capture times as stale, so a replay into them must restamp).
namespace: replay
zenoh: {mode: peer, router: "tcp/127.0.0.1:7449", listen: [tcp/127.0.0.1:0], multicast: false}
scenes:
  - {id: s0, persons: [p0, p1]}
robot: {name: tiago_dual, stands_in_for: p1}
services:
  router:   {}
  ingest:   {source: "mcap:recordings/demo-latest.mcap", rate_hz: 30}
  forecast: {checkpoint: default, device: cpu}
  retarget: {checkpoint: default}
  smooth:   {rate_hz: 200, stale_after_ms: 300}
  recorder: {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}
