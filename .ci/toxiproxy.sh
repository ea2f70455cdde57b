#!/usr/bin/env bash
# Install the Toxiproxy server (a TCP proxy with latency, bandwidth, timeout and down toxics)
# into .venv/toxiproxy/, idempotently; prints the binary's path. The radio-link tests and
# bench/link.py call it. Needs Go (the module is built from source, about 40 s).
set -euo pipefail
VERSION=v2.11.0
DIR="${TOXIPROXY_DIR:-$(cd "$(dirname "$0")/.." && pwd)/.venv/toxiproxy}"
BIN="$DIR/server"
STAMP="$DIR/.version"
if [ -x "$BIN" ] && [ "$(cat "$STAMP" 2>/dev/null)" = "$VERSION" ]; then echo "$BIN"; exit 0; fi
command -v go >/dev/null || { echo "Go is not installed: Toxiproxy is built with 'go install'" >&2; exit 3; }
mkdir -p "$DIR"
GOBIN="$DIR" GOFLAGS=-mod=mod go install "github.com/Shopify/toxiproxy/v2/cmd/server@$VERSION" >&2
echo "$VERSION" > "$STAMP"
echo "$BIN"
