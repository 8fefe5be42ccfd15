# The image deploy/k8s runs: goalrl on PATH, MuJoCo's library beside it, the Gymnasium models.
#   docker build -t goalrl:latest -f deploy/Dockerfile .
# Not built by CI (its machines run no container daemon); the steps are those of a fresh
# checkout (README: scripts/setup.sh, then cargo build --release --locked).
FROM rust:1-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-pip && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN bash scripts/setup.sh && cargo build --release --locked

FROM debian:bookworm-slim
# The binary's run path names /src/.deps/mujoco, so the library keeps that path.
COPY --from=build /src/.deps /src/.deps
COPY --from=build /src/target/release/goalrl /usr/local/bin/goalrl
WORKDIR /work
ENTRYPOINT []
CMD ["goalrl", "--help"]
