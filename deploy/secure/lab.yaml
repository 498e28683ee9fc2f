# Secure multi-host profile (template): TLS transport, user/password authentication and access
# control at the router, so that only the retarget service may publish robot targets and only the
# smoother may publish robot commands. See docs/security.md.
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
  config:
    transport/link/tls/root_ca_certificate: "${ECHO_HRI_SECRETS}/ca.pem"
    transport/link/tls/verify_name_on_connect: true
  auth: {user: "{service}", password_file: "${ECHO_HRI_SECRETS}/{service}.pw"}
  router_config:
    transport/link/tls/listen_certificate: "${ECHO_HRI_SECRETS}/router.pem"
    transport/link/tls/listen_private_key: "${ECHO_HRI_SECRETS}/router.key"
    transport/auth/usrpwd/dictionary_file: "${ECHO_HRI_SECRETS}/credentials.txt"
    access_control:
      enabled: true
      default_permission: deny      # what no rule allows is dropped
      rules:
        - id: declare                 # subscribe, liveliness and queries: any authenticated service
          permission: allow
          flows: [ingress, egress]
          messages: [declare_subscriber, declare_queryable, query, reply, liveliness_token,
                     liveliness_query, declare_liveliness_subscriber]
          key_exprs: ["echo/**"]
        - id: deliver                 # the router may forward whatever it admitted
          permission: allow
          flows: [egress]
          messages: [put]
          key_exprs: ["echo/**"]
        - id: publish_data            # skeletons, forecasts, intents, stats
          permission: allow
          flows: [ingress]
          messages: [put]
          key_exprs: ["echo/*/scene/**", "echo/*/stats/*"]
        - id: publish_target
          permission: allow
          flows: [ingress]
          messages: [put]
          key_exprs: ["echo/*/robot/*/target"]
        - id: publish_command
          permission: allow
          flows: [ingress]
          messages: [put]
          key_exprs: ["echo/*/robot/*/command"]
      subjects:
        - {id: any_authenticated}     # no criteria: every session that passed usrpwd + TLS
        - {id: retargeters, usernames: [retarget]}
        - {id: smoothers, usernames: [smooth]}
      policies:
        - {rules: [declare, deliver, publish_data], subjects: [any_authenticated]}
        - {rules: [publish_target], subjects: [retargeters]}
        - {rules: [publish_command], subjects: [smoothers]}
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
