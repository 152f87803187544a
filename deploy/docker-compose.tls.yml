# The deployment over TLS with mutual authentication, over docker-compose.yml:
# the router listens on tls/ only, every service connects to tls/router:7447
# with its own certificate (its role's name as the common name, which the
# router's access control checks together with the user name), all signed by
# the deployment's CA. Make the certificates first (never commit them):
#   target/release/petrel-ctl certs --out deploy/certs --hosts router,localhost,127.0.0.1
#   cd deploy && docker-compose -f docker-compose.yml -f docker-compose.tls.yml \
#     up --abort-on-container-exit --exit-code-from sim
version: "2.4"

x-tls: &tls
  volumes: ["./certs:/certs:ro"]

services:
  router:
    <<: *tls
    environment:
      PETREL_LISTEN: tls/0.0.0.0:7447
      PETREL_TLS_CA: /certs/ca.pem
      PETREL_TLS_CERT: /certs/router.pem
      PETREL_TLS_KEY: /certs/router.key
  relay:
    <<: *tls
    environment: {PETREL_CONNECT: "tls/router:7447", PETREL_TLS_CA: /certs/ca.pem, PETREL_TLS_CERT: /certs/relay.pem, PETREL_TLS_KEY: /certs/relay.key}
  tracker:
    <<: *tls
    environment: {PETREL_CONNECT: "tls/router:7447", PETREL_TLS_CA: /certs/ca.pem, PETREL_TLS_CERT: /certs/tracker.pem, PETREL_TLS_KEY: /certs/tracker.key}
  projector:
    <<: *tls
    environment: {PETREL_CONNECT: "tls/router:7447", PETREL_TLS_CA: /certs/ca.pem, PETREL_TLS_CERT: /certs/projector.pem, PETREL_TLS_KEY: /certs/projector.key}
  sampler:
    <<: *tls
    environment: {PETREL_CONNECT: "tls/router:7447", PETREL_TLS_CA: /certs/ca.pem, PETREL_TLS_CERT: /certs/sampler.pem, PETREL_TLS_KEY: /certs/sampler.key}
  edge:
    <<: *tls
    environment: {PETREL_CONNECT: "tls/router:7447", PETREL_TLS_CA: /certs/ca.pem, PETREL_TLS_CERT: /certs/edge.pem, PETREL_TLS_KEY: /certs/edge.key}
  sim:
    volumes: ["./out:/out", "./certs:/certs:ro"]
    environment: {PETREL_CONNECT: "tls/router:7447", PETREL_TLS_CA: /certs/ca.pem, PETREL_TLS_CERT: /certs/sim.pem, PETREL_TLS_KEY: /certs/sim.key}
