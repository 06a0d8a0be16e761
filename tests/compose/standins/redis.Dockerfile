# Stand-in for redis:7.2, from Debian's redis-server (7.0, which reads deploy/redis.conf as is).
ARG DEBIAN_IMAGE
FROM ${DEBIAN_IMAGE}
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends redis-server \
    && rm -rf /var/lib/apt/lists/* && mkdir -p /data /usr/local/etc/redis
WORKDIR /data
CMD ["redis-server"]
