#!/usr/bin/env bash
# Tools the engine tests use (idempotent): Mono's C# compiler (Debian mono-mcs: compiles
# runtimes/unity/PrtBaker.cs), headless Chromium (Debian chromium: scripts/prt-web --screenshot)
# and the three.js runtime's npm package (runtimes/threejs/package-lock.json → build/engines-node).
# Without root or apt-get it says what is missing; the tests that need it then skip.
set -uo pipefail
cd "$(dirname "$0")/.."
need=()
command -v mcs >/dev/null 2>&1 && command -v mono >/dev/null 2>&1 || need+=(mono-mcs)
command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || need+=(chromium)
if [ ${#need[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null \
      || echo "setup_engines: apt-get install ${need[*]} failed" >&2
  else
    echo "setup_engines: please install ${need[*]} (Debian: apt-get install -y ${need[*]}); engine tests will skip" >&2
  fi
fi
if command -v npm >/dev/null 2>&1; then
  mkdir -p build/engines-node
  if ! cmp -s runtimes/threejs/package-lock.json build/engines-node/.lock-installed; then
    cp runtimes/threejs/package.json runtimes/threejs/package-lock.json build/engines-node/
    (cd build/engines-node && npm ci --no-audit --no-fund >/dev/null) \
      && cp runtimes/threejs/package-lock.json build/engines-node/.lock-installed \
      || echo "setup_engines: npm ci (three.js) failed" >&2
  fi
fi
exit 0
