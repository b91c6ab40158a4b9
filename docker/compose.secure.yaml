# The secured variant (docs/security.md): a Zenoh router with mutual TLS and access control,
# the gateway and the example subscriber authenticating to it with their own certificates.
#   stabplat certs docker/secrets --name gateway --name operator --name reader \
#       --name router=zenoh-router
#   openssl rand -hex 32 > docker/secrets/operator_token     # the REST bearer token
#   chmod 644 docker/secrets/*.key docker/secrets/operator_token  # see "Compose" in security.md
#   docker compose -f docker/compose.secure.yaml up --build
# The router's configuration is docker/zenoh-router.json5, written by
#   stabplat zenoh-router-config --device sim --security tls --ca /run/secrets/ca.pem \
#       --cert /run/secrets/router.pem --key /run/secrets/router.key
# Only the router's TLS port and the gateway's HTTPS port are published, on loopback.
name: stabplat-secure

services:
  zenoh-router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.0}
    restart: unless-stopped
    init: true
    command: ["-c", "/etc/zenoh/router.json5"]
    configs:
      - source: router-config
        target: /etc/zenoh/router.json5
    secrets: [ca.pem, router.pem, router.key]
    ports:
      - "127.0.0.1:7447:7447"  # tls/ only: a client needs a certificate from the lab CA

  gateway:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: stabplat:latest
    restart: unless-stopped
    init: true
    environment:
      STABPLAT_DEVICE: sim
      STABPLAT_ZENOH__MODE: client
      STABPLAT_ZENOH__LISTEN: "[]"
      STABPLAT_ZENOH__CONNECT: '["tls/zenoh-router:7447"]'
      STABPLAT_SECURITY__MODE: tls
      STABPLAT_SECURITY__CA_FILE: /run/secrets/ca.pem
      STABPLAT_SECURITY__CERT_FILE: /run/secrets/gateway.pem  # also serves HTTPS
      STABPLAT_SECURITY__KEY_FILE: /run/secrets/gateway.key
    secrets: [ca.pem, gateway.pem, gateway.key, operator_token]
    # The bearer token comes from a secret file, never from the compose file or the image.
    entrypoint:
      - sh
      - -c
      - 'STABPLAT_HTTP__TOKEN="$$(cat /run/secrets/operator_token)" exec stabplat run "$$@"'
      - stabplat
    ports:
      - "127.0.0.1:8000:8000"  # HTTPS; the lab CA (ca.pem) verifies it
    volumes:
      - gateway-config:/data
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import ssl, sys, urllib.request; ctx = ssl.create_default_context(cafile='/run/secrets/ca.pem'); sys.exit(0 if urllib.request.urlopen('https://localhost:8000/health', timeout=2, context=ctx).status == 200 else 1)"
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3

  subscriber:
    image: stabplat:latest
    pull_policy: never  # the image the gateway service builds
    restart: unless-stopped
    init: true
    entrypoint: ["python", "examples/subscribe_attitude.py"]
    command:
      - --connect
      - tls/zenoh-router:7447
      - --ca
      - /run/secrets/ca.pem
      - --cert
      - /run/secrets/reader.pem
      - --private-key
      - /run/secrets/reader.key
    secrets: [ca.pem, reader.pem, reader.key]

configs:
  router-config:
    file: ./zenoh-router.json5

secrets:
  ca.pem:
    file: ${STABPLAT_SECRETS:-./secrets}/ca.pem
  router.pem:
    file: ${STABPLAT_SECRETS:-./secrets}/router.pem
  router.key:
    file: ${STABPLAT_SECRETS:-./secrets}/router.key
  gateway.pem:
    file: ${STABPLAT_SECRETS:-./secrets}/gateway.pem
  gateway.key:
    file: ${STABPLAT_SECRETS:-./secrets}/gateway.key
  reader.pem:
    file: ${STABPLAT_SECRETS:-./secrets}/reader.pem
  reader.key:
    file: ${STABPLAT_SECRETS:-./secrets}/reader.key
  operator_token:
    file: ${STABPLAT_SECRETS:-./secrets}/operator_token

volumes:
  gateway-config:
