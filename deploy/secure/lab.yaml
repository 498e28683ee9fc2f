# Secure multi-host profile (template): TLS transport, user/password authentication and access
# control by role at the router: each service's user may put exactly the keys it publishes plus
# its own stats and health token (ingest: skeletons; trackers: external skeletons; operators:
# intents; forecast: forecasts; retarget: targets; smooth: commands). See docs/security.md.
#
# No secret lives here. Every path points into $ECHO_HRI_SECRETS, a directory each host fills
# with only what it needs (never committed):
#   ca.pem                    the CA that signed the router's certificate   (every host)
#   router.pem, router.key    the router's TLS certificate and key          (router host only)
#   credentials.txt           "user:password" lines, one per service        (router host only)
#   <service>.pw              that service's password                       (the host running it)
# `{service}` expands to the service's profile name, so one profile serves every process.
#
# On each host: ECHO_HRI_SECRETS=/etc/echo-hri/secrets \
#   echo-hri launch deploy/secure/lab.yaml --host <name> --set zenoh.router=tls/<hub-ip>:7447
# (the launcher's own health session authenticates as user `client`: give the hub a client.pw).
namespace: lab
zenoh:
  mode: client                      # everything routes through the router: the ACL sees every put
  router: tls/127.0.0.1:7447        # the hub's address (must be in router.pem's subjectAltName)
  multicast: false
  publisher_cache: 300              # last 300 samples per key kept for a restarted recorder (10 s at 30 Hz)
  # Mutual TLS (the router also checks each client's certificate), add with --set or here:
  #   transport/link/tls/enable_mtls: true
  #   transport/link/tls/connect_certificate: "${ECHO_HRI_SECRETS}/{service}.pem"   # signed by ca.pem
  #   transport/link/tls/connect_private_key: "${ECHO_HRI_SECRETS}/{service}.key"
  config:
    transport/link/tls/root_ca_certificate: "${ECHO_HRI_SECRETS}/ca.pem"
    transport/link/tls/verify_name_on_connect: true
  auth: {user: "{service}", password_file: "${ECHO_HRI_SECRETS}/{service}.pw"}
  router_config:
    transport/link/tls/listen_certificate: "${ECHO_HRI_SECRETS}/router.pem"
    transport/link/tls/listen_private_key: "${ECHO_HRI_SECRETS}/router.key"
    transport/auth/usrpwd/dictionary_file: "${ECHO_HRI_SECRETS}/credentials.txt"
    access_control:                 # authorisation by role: each user may put exactly what it publishes
      enabled: true
      default_permission: deny      # what no rule allows is dropped at the router
      rules:
        - id: deliver               # the router forwards what it admitted (ingress decides)
          permission: allow
          flows: [egress]
          messages: [put, delete, declare_subscriber, declare_queryable, query, reply, liveliness_token,
                     liveliness_query, declare_liveliness_subscriber]
          key_exprs: ["echo/**", "echo/**/@adv/**"]
        - id: listen                # reading is open to every authenticated user: subscribe, query, watch health
          permission: allow
          flows: [ingress]
          messages: [declare_subscriber, query, liveliness_query, declare_liveliness_subscriber]
          key_exprs: ["echo/**", "echo/**/@adv/**"]
        # Publishing: put, plus the publisher cache's queryable/replies/token under <key>/@adv/**
        # (zenoh.publisher_cache), on the keys of one role only.
        - {id: put_skeleton, permission: allow, flows: [ingress], messages: &pub [put, declare_queryable, reply, liveliness_token],
           key_exprs: ["echo/*/scene/*/human/*/skeleton", "echo/*/scene/*/human/*/skeleton/@adv/**"]}
        - {id: put_external, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/scene/*/human/*/external", "echo/*/scene/*/human/*/external/@adv/**"]}
        - {id: put_intent, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/scene/*/intent", "echo/*/scene/*/intent/@adv/**"]}
        - {id: latch_intent, permission: allow, flows: [ingress], messages: [declare_queryable, reply],
           key_exprs: ["echo/*/scene/*/intent"]}
        - {id: put_forecast, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/scene/*/forecast", "echo/*/scene/*/forecast/@adv/**"]}
        - {id: put_target, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/robot/*/target", "echo/*/robot/*/target/@adv/**"]}
        - {id: put_command, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/robot/*/command", "echo/*/robot/*/command/@adv/**"]}
        - {id: put_state, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/robot/*/state", "echo/*/robot/*/state/@adv/**"]}
        - id: answer_command        # the robot answers a restarted smoother: "which command do you hold?"
          permission: allow
          flows: [ingress]
          messages: [declare_queryable, reply]
          key_exprs: ["echo/*/robot/*/command"]
        # Every service: its own stats and its own health token, nobody else's.
        - {id: own_router, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/router", "echo/*/stats/router/@adv/**", "echo/*/health/router"]}
        - {id: own_ingest, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/ingest", "echo/*/stats/ingest/@adv/**", "echo/*/health/ingest"]}
        - {id: own_forecast, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/forecast", "echo/*/stats/forecast/@adv/**", "echo/*/health/forecast"]}
        - {id: own_retarget, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/retarget", "echo/*/stats/retarget/@adv/**", "echo/*/health/retarget"]}
        - {id: own_smooth, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/smooth", "echo/*/stats/smooth/@adv/**", "echo/*/health/smooth"]}
        - {id: own_recorder, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/recorder", "echo/*/stats/recorder/@adv/**", "echo/*/health/recorder"]}
        - {id: own_sim, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/sim", "echo/*/stats/sim/@adv/**", "echo/*/health/sim"]}
        - {id: own_ros2, permission: allow, flows: [ingress], messages: *pub,
           key_exprs: ["echo/*/stats/ros2", "echo/*/stats/ros2/@adv/**", "echo/*/health/ros2"]}
      subjects:
        - {id: authenticated}       # no criteria: every session that passed usrpwd + TLS
        - {id: router, usernames: [router]}
        - {id: ingest, usernames: [ingest]}
        - {id: trackers, usernames: [tracker]}
        - {id: operators, usernames: [client, operator]}
        - {id: forecast, usernames: [forecast]}
        - {id: retarget, usernames: [retarget]}
        - {id: smooth, usernames: [smooth]}
        - {id: recorder, usernames: [recorder]}
        - {id: robots, usernames: [sim, ros2]}
        - {id: sim, usernames: [sim]}
        - {id: ros2, usernames: [ros2]}
      policies:
        - {rules: [deliver, listen], subjects: [authenticated]}
        - {rules: [put_skeleton, own_ingest], subjects: [ingest]}
        - {rules: [put_external], subjects: [trackers]}
        - {rules: [put_intent], subjects: [operators]}
        - {rules: [latch_intent, own_router], subjects: [router]}
        - {rules: [put_forecast, latch_intent, own_forecast], subjects: [forecast]}
        - {rules: [put_target, own_retarget], subjects: [retarget]}
        - {rules: [put_command, own_smooth], subjects: [smooth]}
        - {rules: [own_recorder], subjects: [recorder]}
        - {rules: [put_state, answer_command], subjects: [robots]}
        - {rules: [own_sim], subjects: [sim]}
        - {rules: [own_ros2], subjects: [ros2]}
scenes: {count: 2, persons: [p0, p1], prefix: room}
robot: {name: tiago_dual, stands_in_for: p1, scene: room0}
services:
  router:   {}
  ingest:   {source: "synthetic?n=8&seed=1&duration=6", rate_hz: 30}
  forecast: {checkpoint: default}
  retarget: {checkpoint: default}
  smooth:   {rate_hz: 200, stale_after_ms: 300}
  recorder: {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}
hosts:                              # tests/test_multihost.py runs exactly this split in netns hosts
  hub:     [router, recorder]
  sensors: [ingest]
  robot:   [forecast, retarget, smooth]
