# Petrel as one container per service on a zenoh router: the simulator plays
# $SCENARIO (default dynamic-1) and writes its report to ./out.
#   deploy/build-image.sh
#   SCENARIO=dynamic-2 docker-compose -f deploy/docker-compose.yml up --exit-code-from sim
# (`--exit-code-from` stops everything when any container stops, the router
# included; deploy/test-compose.sh starts them detached and waits for the
# simulator instead, so a service that dies and is started again is survived
# and reported.)
# The projection service runs 3 replicas (`scale`; change it with
# `--scale projector=N`). Docker networks carry no multicast: every service
# connects to the router by name. The router (deploy/router.json5) admits only
# sessions with the credentials of deploy/credentials.txt (demonstration
# values: replace them) and lets only the sampler publish plans and only the
# operator roles (operator, sim) set goals.
version: "2.4"

x-petrel: &petrel
  image: petrel:latest
  depends_on: [router]
  init: true
  # A service that dies is started again, as a deployment should (every
  # session reconnects by itself; `tests/faults.rs`); the simulator, which
  # ends with its mission, is not.
  restart: on-failure
  stop_grace_period: 5s
  # Where every service connects (docker-compose.tls.yml: tls/router:7447).
  environment:
    PETREL_CONNECT: tcp/router:7447

services:
  router:
    image: petrel:latest
    init: true
    restart: on-failure
    # Where it was, should it ever abort.
    environment:
      RUST_BACKTRACE: "1"
    command: ["petrel-router", "-c", "deploy/router.json5"]
  relay:
    <<: *petrel
    command: ["petrel-relay", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--cfg", "transport/auth/usrpwd/user:\"relay\"", "--cfg", "transport/auth/usrpwd/password:\"relay-secret\"",
              "-m", "client"]
  tracker:
    <<: *petrel
    command: ["petrel-tracker", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--kind", "associate", "--cfg", "transport/auth/usrpwd/user:\"tracker\"", "--cfg", "transport/auth/usrpwd/password:\"tracker-secret\"",
              "-m", "client"]
  projector:
    <<: *petrel
    scale: 3
    command: ["petrel-projector", "--threads", "1", "--cfg", "transport/auth/usrpwd/user:\"projector\"", "--cfg", "transport/auth/usrpwd/password:\"projector-secret\"",
              "-m", "client"]
  sampler:
    <<: *petrel
    command: ["petrel-sampler", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--planner", "${PLANNER:-dsafempc}", "--cfg", "transport/auth/usrpwd/user:\"sampler\"", "--cfg", "transport/auth/usrpwd/password:\"sampler-secret\"",
              "-m", "client"]
  edge:
    <<: *petrel
    command: ["petrel-edge", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--cfg", "transport/auth/usrpwd/user:\"edge\"", "--cfg", "transport/auth/usrpwd/password:\"edge-secret\"",
              "-m", "client"]
  sim:
    <<: *petrel
    depends_on: [router, relay, tracker, projector, sampler, edge]
    restart: "no"
    command: ["petrel-sim", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--planner", "${PLANNER:-dsafempc}",
              "--wait-for", "relay,tracker,projector,sampler,edge", "--report", "/out/${SCENARIO:-dynamic-1}",
              "--cfg", "transport/auth/usrpwd/user:\"sim\"", "--cfg", "transport/auth/usrpwd/password:\"sim-secret\"",
              "-m", "client"]
    volumes: ["./out:/out"]
